"""The worker processes of the B-rep build: a pool whose workers hold the bars, and what they share.

The bars are installed once per process (:func:`install_bars`, the pool's
initializer, also run in the parent, which does the last merges and the
sewing itself); jobs then carry only indices. Workers are forked so they
inherit the imports (spawn would re-import OCP per worker, about 1-2 s).
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import sys
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path

import numpy as np
from OCP.BRepCheck import BRepCheck_Analyzer, BRepCheck_NoError, BRepCheck_Shell, BRepCheck_Solid
from OCP.TopAbs import TopAbs_COMPOUND, TopAbs_FACE, TopAbs_SHELL, TopAbs_SOLID
from OCP.TopoDS import TopoDS, TopoDS_Iterator, TopoDS_Shape

from ..guard import aborting, worker_init
from ..threads import WORKERS_ENV, threads
from .bars import BarSet
from .mesh_check import CHECK_SEGMENTS, mesh_union_manifold
from .occ import compound, subshapes

_BARS: BarSet | None = None  # the bars, installed once per worker process


def install_bars(bars: BarSet) -> None:
    """Make ``bars`` this process's bars (pool initializer)."""
    global _BARS
    _BARS = bars


def current_bars() -> BarSet:
    """The bars installed in this process (by :func:`worker_pool` or :func:`install_bars`)."""
    if _BARS is None:
        raise RuntimeError("no bars installed in this process: call worker_pool() or install_bars() first")
    return _BARS


def default_workers() -> int:
    """The B-rep's worker processes: :func:`splintcad.threads.threads` (``$SPLINTCAD_WORKERS``,
    :data:`WORKERS_ENV`, if set, else ``min(2, cores)``).

    A batch running several builds side by side sets the variable so that
    builds x workers stays within the cores.
    """
    return threads()


def _init_worker(bars: BarSet) -> None:
    worker_init()  # die with the parent, leave SIGINT to it
    install_bars(bars)


class WorkerPool(ProcessPoolExecutor):
    """A process pool that, when shut down while the build is failing or being stopped (an
    exception on its way, a signal, the time budget), terminates its workers instead of
    waiting for their jobs, so no worker outlives the build."""

    def shutdown(self, wait: bool = True, *, cancel_futures: bool = False) -> None:
        if not (aborting() or sys.exc_info()[0] is not None):
            super().shutdown(wait, cancel_futures=cancel_futures)
            return
        self.terminate()

    def terminate(self) -> None:
        """End the workers now, whatever they are doing (their results are not wanted), and shut down."""
        processes = list((getattr(self, "_processes", None) or {}).values())
        # Executor.map cancels its futures when the caller is interrupted; Python 3.11's manager
        # thread would then fail on them (InvalidStateError) when it finds the workers gone.
        pending = getattr(self, "_pending_work_items", None) or {}
        for work_id, item in list(pending.items()):
            if item.future.cancelled():
                pending.pop(work_id, None)
        for p in processes:
            try:
                p.terminate()
            except (OSError, ValueError, AttributeError):
                pass
        for p in processes:
            try:
                p.join(5)
                if p.is_alive():
                    p.kill()
                    p.join(1)
            except (OSError, ValueError, AssertionError, AttributeError):
                pass
        # Not cancel_futures: the manager thread then fails the pending futures itself (as broken);
        # cancelling them first makes it raise InvalidStateError on Python 3.11.
        super().shutdown(wait=True)


def worker_pool(bars: BarSet, workers: int) -> ProcessPoolExecutor | None:
    """A pool of ``workers`` processes that know the bars (None for 1: run here); this process knows them too."""
    install_bars(bars)  # the parent runs the last merges / the sewing itself
    if workers <= 1:
        return None
    # fork: workers inherit the bars and the imports (spawn would re-import
    # OCP per worker, ~1-2 s, and re-run an unguarded __main__). The pool is
    # made before this process runs any threaded OCCT code.
    return fork_pool(workers, _init_worker, (bars,))


def fork_pool(workers: int, initializer=worker_init, initargs: tuple = ()) -> WorkerPool:
    """A :class:`WorkerPool` of ``workers`` forked processes (spawned where there is no fork).

    Forked workers inherit this process's imports and data (module globals set
    before the first job is submitted, when the workers start). They must not
    use OCCT's thread pool (parallel BRepMesh, booleans or checks) once this
    process has: its threads are not copied.
    """
    methods = multiprocessing.get_all_start_methods()
    ctx = multiprocessing.get_context("fork" if "fork" in methods else "spawn")
    return WorkerPool(workers, mp_context=ctx, initializer=initializer, initargs=initargs)


def mesh_union_volume() -> tuple[float, int]:
    """(volume mm^3, connected components) of the mesh union of all the worker's bars.

    Run on one core: manifold3d's thread pool (TBB) takes a thread per core the process may use,
    but it runs beside the other workers, which keep both cores busy; there its second thread only
    adds CPU time (waiting and sharing work), not speed."""
    with one_core():
        mesh = mesh_union_manifold(current_bars(), segments=CHECK_SEGMENTS)
        return mesh.volume(), len(mesh.decompose())


@contextlib.contextmanager
def one_core():
    """This process kept to the core it runs on for the ``with`` block (Linux; elsewhere a no-op),
    so a thread pool started inside sizes itself to one thread (one started before keeps its
    threads, on that core)."""
    restore = None  # the cores to give back, once pinned
    if hasattr(os, "sched_setaffinity"):
        cores = os.sched_getaffinity(0)
        try:
            here = int(Path("/proc/self/stat").read_text().rsplit(")", 1)[1].split()[36])  # field 39: the core
        except (OSError, IndexError, ValueError):
            here = min(cores)
        try:
            os.sched_setaffinity(0, {here if here in cores else min(cores)})
            restore = cores
        except OSError:  # not allowed here (a container's CPU set changed meanwhile): run as it is
            pass
    try:
        yield
    finally:
        if restore is not None:
            os.sched_setaffinity(0, restore)


class PendingMesh:
    """The final check's mesh union of all bars (:func:`mesh_union_volume`), computed by a worker of
    ``pool`` after the jobs queued before it (so it fills the core this process leaves idle while it
    sews and checks the solid), or here when there is no pool. :meth:`result` waits for it and
    ends the pool; :meth:`close` ends the pool without waiting (the solid failed: not wanted)."""

    def __init__(self, pool: ProcessPoolExecutor | None):
        self._pool = pool
        self._future = None if pool is None else pool.submit(mesh_union_volume)
        self._value: tuple[float, int] | None = None

    def result(self) -> tuple[float, int]:
        """(volume mm^3, pieces) of the mesh union."""
        if self._value is None:
            try:
                self._value = mesh_union_volume() if self._future is None else self._future.result()
            finally:
                self.close(wait=False)  # its process exits on its own (tearing down a forked copy takes a while)
        return self._value

    def close(self, wait: bool = True) -> None:
        """End the pool: at once while the mesh union still runs, else once its result is in (its
        process gone on return, unless not ``wait``)."""
        pool, self._pool = self._pool, None
        if pool is None:
            return
        if self._future is not None and not self._future.done() and isinstance(pool, WorkerPool):
            pool.terminate()
        else:
            pool.shutdown(wait=wait)


_TO_CHECK: dict[int, tuple] = {}
"""Per :func:`check_valid` call, the faces to check and an event the first worker job sets when it
starts: forked workers inherit them (nothing is sent)."""

STARTUP_WAIT_S = 10.0
"""How long :func:`check_valid` waits for its worker to start before checking its own faces (s)."""


def _children(shape: TopoDS_Shape) -> list:
    it, out = TopoDS_Iterator(shape), []
    while it.More():
        out.append(it.Value())
        it.Next()
    return out


def _solids_by_levels(shape: TopoDS_Shape) -> list | None:
    """The solids of a compound whose children are solids made of shells made of faces (what the
    B-rep routes give), each with its shells; None for any other structure."""
    if shape.ShapeType() != TopAbs_COMPOUND:
        return None
    out = []
    for solid in _children(shape):
        shells = _children(solid) if solid.ShapeType() == TopAbs_SOLID else []
        if not shells or any(s.ShapeType() != TopAbs_SHELL or
                             any(f.ShapeType() != TopAbs_FACE for f in _children(s)) for s in shells):
            return None
        out.append((TopoDS.Solid_s(solid), [TopoDS.Shell_s(s) for s in shells]))
    return out


def _no_error(statuses) -> bool:
    return all(s == BRepCheck_NoError for s in statuses)


def faces_valid(faces) -> bool:
    """BRepCheck of ``faces`` with their wires, edges and vertices (geometric controls, one thread)."""
    return bool(BRepCheck_Analyzer(compound(faces), True, False).IsValid())


def _check_chunk(token: int, start: int, stop: int) -> bool:
    faces, started = _TO_CHECK[token]
    started.set()
    return faces_valid(faces[start:stop])


def check_valid(shape: TopoDS_Shape, workers: int = 1) -> bool:
    """``BRepCheck_Analyzer``'s verdict on ``shape`` (geometric controls on), its faces checked in
    ``workers`` processes side by side.

    OCCT's own parallel mode builds every sub-shape's result (where the geometric
    checks run) in one thread, so it is no faster. A face's checks (its wires,
    its edges in its context and against all their curves, its vertices) do
    not depend on the other faces, so the faces are dealt in ``workers`` runs of
    OCCT's order, one checked here and the others in forked processes; the shells
    (connected, closed, oriented in their solid) and solids are checked here as
    the analyzer checks them. Together that is every check the analyzer makes
    of the whole shape. A shape other than a compound of solids of shells of
    faces, one worker, or no worker to be had, is checked here in one go.
    """
    levels = _solids_by_levels(shape) if workers > 1 else None
    if levels is None:
        return bool(BRepCheck_Analyzer(shape, True, False).IsValid())
    for solid, shells in levels:
        if not _no_error(BRepCheck_Solid(solid).Status()):
            return False
        for shell in shells:
            check = BRepCheck_Shell(shell)
            if not _no_error(check.Status()):
                return False
            check.InContext(solid)
            if not _no_error(check.StatusOnShape(solid)):
                return False
    faces = subshapes(shape, TopAbs_FACE)
    bounds = np.linspace(0, len(faces), min(workers, max(len(faces), 1)) + 1).round().astype(int).tolist()
    runs = list(zip(bounds[:-1], bounds[1:]))
    token = id(faces)
    pool, futures = None, []
    try:
        if len(runs) > 1 and "fork" in multiprocessing.get_all_start_methods():
            started = multiprocessing.get_context("fork").Event()
            _TO_CHECK[token] = (faces, started)  # before the pool forks
            try:
                pool = fork_pool(len(runs) - 1)
                futures = [pool.submit(_check_chunk, token, a, b) for a, b in runs[1:]]
                # The pool's feeder thread hands the jobs over only while this thread lets it run, and
                # OCCT's check holds the interpreter: wait until the first job has started.
                started.wait(STARTUP_WAIT_S)
            except Exception:  # no workers here (a daemon process may not start any): all here
                futures = []
        ok = faces_valid(faces[runs[0][0]:runs[0][1]])
        done = 1
        try:
            for future in futures:
                ok = future.result() and ok
                done += 1
        except BrokenProcessPool:
            pass  # a worker died (out of memory, say): what it had is checked here
        for a, b in runs[done:]:
            ok = faces_valid(faces[a:b]) and ok
        return ok
    finally:
        if pool is not None:
            pool.shutdown(wait=False)  # every result is in (or an exception ends the workers: WorkerPool)
        _TO_CHECK.pop(token, None)
