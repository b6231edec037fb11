"""A fixed reference workload, timed beside a benchmark to show how fast the machine is right now.

This VM's speed drifts within the hour (the same build needs more CPU seconds
too), so a figure alone cannot tell a faster change from a faster hour. The
benchmarks print this workload's time before and after their runs, a rough
guide to the machine's pace meanwhile; to compare two versions, run them
alternately in the same hour.

The work is single-threaded and of the pipeline's kinds: an OCCT boolean of
bars and a sphere with its tessellation, numpy sorting and a KD-tree query,
and a pure Python loop. :func:`pair_seconds` runs it on both cores at once, the
pace the build's parallel stages see: on this VM each core is slower while the
other works too.

    .venv/bin/python bench/reference.py
"""

from __future__ import annotations

import multiprocessing
import statistics
import time

import numpy as np
from OCP.BRepAlgoAPI import BRepAlgoAPI_Fuse
from OCP.BRepMesh import BRepMesh_IncrementalMesh
from OCP.BRepPrimAPI import BRepPrimAPI_MakeCylinder, BRepPrimAPI_MakeSphere
from OCP.gp import gp_Ax2, gp_Dir, gp_Pnt
from OCP.TopTools import TopTools_ListOfShape
from scipy.spatial import cKDTree


def _occt() -> None:
    hub = BRepPrimAPI_MakeSphere(gp_Pnt(0, 0, 0), 2.5).Shape()
    bars = TopTools_ListOfShape()
    for k in range(6):
        a = np.pi * k / 3
        bars.Append(BRepPrimAPI_MakeCylinder(gp_Ax2(gp_Pnt(0, 0, 0), gp_Dir(np.cos(a), np.sin(a), 0.1 * k)),
                                             2.0, 12.0).Shape())
    args = TopTools_ListOfShape()
    args.Append(hub)
    fuse = BRepAlgoAPI_Fuse()
    fuse.SetArguments(args)
    fuse.SetTools(bars)
    fuse.SetRunParallel(False)
    fuse.Build()
    BRepMesh_IncrementalMesh(fuse.Shape(), 0.01, False, 0.3, False)


def _numpy() -> None:
    rng = np.random.default_rng(0)
    np.sort(rng.random(1_000_000))
    pts = rng.random((100_000, 3))
    cKDTree(pts).query(rng.random((100_000, 3)), k=4)


def _python() -> None:
    total = 0
    for i in range(1_000_000):
        total += i % 7
    assert total > 0


def reference_seconds(runs: int = 3) -> float:
    """Median wall time (s) of ``runs`` runs of the reference workload (about 1 s each)."""
    times = []
    for _ in range(runs):
        t = time.perf_counter()
        _occt()
        _numpy()
        _python()
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def _timed_after(barrier, out) -> None:
    _occt()  # its first call sets OCCT up: off the clock; then both processes start together
    barrier.wait()
    out.put(reference_seconds(runs=1))


def pair_seconds() -> float:
    """Mean wall time (s) of one run of the workload in each of two processes running at once."""
    ctx = multiprocessing.get_context("fork")
    barrier, out = ctx.Barrier(2), ctx.Queue()
    workers = [ctx.Process(target=_timed_after, args=(barrier, out)) for _ in range(2)]
    for w in workers:
        w.start()
    times = [out.get(timeout=120) for _ in workers]  # a worker that died raises queue.Empty, not a hang
    for w in workers:
        w.join()
    return statistics.fmean(times)


if __name__ == "__main__":
    print(f"reference workload: {reference_seconds():.3f} s (median of 3), "
          f"{pair_seconds():.3f} s on both cores at once")
