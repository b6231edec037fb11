"""The bisection tree: the second way to fuse a lattice (after the node hubs).

The primitives are sorted by spatial bisection into small leaves, each leaf is
fused in a worker process and checked against the mesh union of its own
primitives, and the results are fused pairwise up the tree, each level's merges
again spread over the workers. OCCT's boolean cost grows faster than linearly
with the number of shapes in one fuse, and one fuse of a whole lattice is slow
and comes out broken, hence the tree.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from OCP.TopoDS import TopoDS_Shape

from ..errors import StageError
from .bars import BarSet, make_primitives
from .mesh_check import VOLUME_TOLERANCE, check_against_mesh
from .occ import from_brep, fuse, solids_of, to_brep, volume_and_centre
from .workers import current_bars, mesh_union_volume, worker_pool


@dataclass(frozen=True)
class FuseJob:
    """A fuse task for a worker: either a leaf (primitive indices) or a merge (two BRep strings)."""

    idx_edges: np.ndarray
    idx_nodes: np.ndarray
    parts: tuple[bytes, ...] = ()
    fuzzy: float = 0.0
    parallel: bool = False


@dataclass(frozen=True)
class FuseOutcome:
    """A worker's fused leaf or merge: its BRep text, its volume (mm^3; NaN for a merge) and the seconds it took."""

    brep: bytes
    volume_mm3: float
    seconds: float


@dataclass(frozen=True, eq=False)
class TreeResult:
    """The bisection tree's solid (:func:`fuse_tree`).

    Attributes:
        shape: the fused solid (a compound from OCCT's fuse).
        volume_mm3: its volume.
        mesh_volume_mm3, mesh_pieces: volume and pieces of the mesh union of all bars, for the final check.
        timing: leaves, and per level (jobs, wall s, summed worker s).
    """

    shape: TopoDS_Shape
    volume_mm3: float
    mesh_volume_mm3: float
    mesh_pieces: int
    timing: dict

    def close(self) -> None:
        """Nothing to end: the tree's workers are done when it is returned."""


def run_job(job: FuseJob) -> FuseOutcome:
    """Worker: fuse one leaf or merge and check it.

    A leaf is checked against the mesh union of its own primitives (solid count
    and volume; a few ms). A merge must be done and must not have more solids
    than its parts. Its volume is not computed (integrating every merge up the
    tree costs several times the final solid's): a merge that lost material
    shows in the final solid's volume, which is compared with the mesh union
    of everything.
    """
    t0 = time.perf_counter()
    bars = current_bars()
    if job.parts:
        shapes = [from_brep(p) for p in job.parts]
        shape = fuse(shapes, job.fuzzy, job.parallel)
        vol = float("nan")
        if len(solids_of(shape)) > sum(len(solids_of(p)) for p in shapes):
            raise StageError("merge produced more solids than its parts")
    else:
        shape = fuse(make_primitives(bars, job.idx_edges, job.idx_nodes), job.fuzzy, job.parallel)
        vol, _, _ = check_against_mesh(shape, bars, job.idx_edges, job.idx_nodes, VOLUME_TOLERANCE)
    return FuseOutcome(to_brep(shape), vol, time.perf_counter() - t0)


def _bisection_order(centres: np.ndarray, leaf_size: int) -> list[np.ndarray]:
    """Split item indices by recursive median bisection along the widest axis.

    Returns the leaves left to right, so neighbouring leaves are spatial
    neighbours and the pairwise merge tree fuses shapes that touch.
    """
    leaves: list[np.ndarray] = []

    def split(idx: np.ndarray) -> None:
        if len(idx) <= leaf_size:
            leaves.append(idx)
            return
        p = centres[idx]
        axis = int(np.argmax(np.ptp(p, axis=0)))
        idx = idx[np.argsort(p[:, axis], kind="stable")]
        half = len(idx) // 2
        split(idx[:half])
        split(idx[half:])

    split(np.arange(len(centres)))
    return leaves


def fuse_tree(bars: BarSet, leaf_size: int, workers: int,
               fuzzy: float) -> TreeResult:
    """Fuse leaves of the bisection (``leaf_size`` primitives each), then merge pairwise level by level."""
    ne = len(bars.edges)
    centres = np.vstack([bars.nodes[bars.edges].mean(axis=1), bars.nodes])
    leaves = _bisection_order(centres, leaf_size)
    # Per leaf: (edge indices, node indices); merges concatenate them.
    groups = [(np.sort(g[g < ne]), np.sort(g[g >= ne] - ne)) for g in leaves]
    jobs = [FuseJob(ie, inn, fuzzy=fuzzy) for ie, inn in groups]
    timing = {"leaves": len(jobs), "levels": []}

    def run(pool, batch: list[FuseJob]) -> list[FuseOutcome]:
        t = time.perf_counter()
        if pool is None or len(batch) == 1:
            out = [run_job(j) for j in batch]
        else:
            out = list(pool.map(run_job, batch))  # map keeps the order: deterministic
        timing["levels"].append((len(batch), round(time.perf_counter() - t, 2),
                                 round(sum(o.seconds for o in out), 2)))
        return out

    mesh_future = None
    pool = worker_pool(bars, workers if len(jobs) > 1 else 1)
    try:
        breps = run(pool, jobs)
        while len(breps) > 1:
            merged_jobs, nxt_groups = [], []
            for i in range(0, len(breps) - 1, 2):
                ie = np.concatenate([groups[i][0], groups[i + 1][0]])
                inn = np.concatenate([groups[i][1], groups[i + 1][1]])
                merged_jobs.append(FuseJob(ie, inn, (breps[i].brep, breps[i + 1].brep), fuzzy,
                                        parallel=len(breps) <= 3))
                nxt_groups.append((ie, inn))
            if len(merged_jobs) == 1 and pool is not None and mesh_future is None:
                # From here on one merge per level runs in this process: let an
                # idle worker compute the final check's mesh union meanwhile.
                mesh_future = pool.submit(mesh_union_volume)
            tail = [breps[-1]] if len(breps) % 2 else []
            if tail:
                nxt_groups.append(groups[-1])
            breps = run(pool, merged_jobs) + tail
            groups = nxt_groups
        mesh = mesh_future.result() if mesh_future is not None else mesh_union_volume()
    finally:
        if pool is not None:
            pool.shutdown()
    shape = from_brep(breps[0].brep)
    return TreeResult(shape, volume_and_centre(shape)[0], mesh[0], mesh[1], timing)
