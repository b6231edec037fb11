"""Surface-constrained mass-spring lattice optimiser (docs/method.md, "The lattice optimisation").

Two modes share one integrator and one surface constraint:

``faithful``
    The paper's scheme, connectivity unchanged but for its ear tips (dropped
    first, see "Ear tips" below). Vertex ``i`` has rest length
    ``c * (mean draft length of the edges at i)``, ``c = 0.5``, so every spring
    starts stretched. Hooke's law, read physically (a stretched spring pulls
    ``i`` towards ``j``): ``F_i = sum_j k_s (|x_j - x_i| - l_i0) e_ij`` with
    ``e_ij = (x_j - x_i) / |x_j - x_i|``. The force is projected onto the plane
    of the support triangle holding ``x_i`` and left unchanged when ``x_i`` lies
    on a support edge or vertex (exactly as printed, so at the first step, when
    every vertex sits on a draft vertex, it is unprojected).

``default``
    DistMesh (Persson & Strang 2004) on the surface: first a few rounds that
    split edges longer than ``4/3 h`` and collapse edges shorter than ``4/5 h``
    (``h`` a uniform target strut length), then the repulsive-only force
    ``F = k_s max(L0 - L, 0)`` with ``L0 = fscale * rms(L)`` and Delaunay edge
    flips whenever vertices have moved ``retri_tol * h`` since the last flips.
    The force is always projected onto the surface's tangent plane.

Shared scheme, per step (explicit Euler, viscous force ``-k_v m v / dt``)::

    v <- v + dt * (F_proj / m - k_v v / dt) = (1 - k_v) v + dt F_proj / m
    x <- closest point of the support to (x + v dt)
    v <- v projected onto the holding triangle's plane (kept on an edge/vertex)

``D(t)`` is the summed distance all vertices moved in step ``t``; the run stops
when ``D(t) / max D < stop_ratio`` (5 %) or after ``max_steps``.

The support is ``lattice.support``: the lattice's ``surface`` when it has one,
else the input's own triangles, frozen at the start; the support's faces never
change, only the lattice's connectivity does (``default`` mode; ear tips in ``faithful``).

Rim rule. Rim (boundary) vertices slide along the rim: each lattice boundary
loop is tied to one boundary loop of the support (the nearest), its vertices'
force and velocity are projected onto that polyline's tangent and their
positions moved back to the closest point of that polyline, so they never leave
it; they are not pinned between their neighbours and may redistribute along the
whole loop. In ``default`` mode rim edges are split and collapsed like any
other, the new vertices put on the same polyline. Interior vertices, in turn,
never come closer to a rim bar ``ab`` of their triangle than ``rim_gap * |ab|``
(a move that would is cancelled): DistMesh's outward push otherwise drives a
node onto the rim between two rim nodes, a flat triangle no flip can mend.

Ear tips (``drop_ears``, on in ``faithful`` mode). Before relaxing, every ear
tip, a rim vertex in exactly one triangle (degree 2, both its bars on the rim),
is dropped with its triangle; the rim then runs along the ear's third edge, the
chord, whose two ends stay rim vertices sliding on the support's rim polyline
as above (the support itself, ear included, is unchanged, so every node still
lies on the draft surface). Nothing else changes: the other vertices keep their
order (:attr:`OptimizeResult.dropped_vertices` and ``source_vertices`` give the
index map), the other faces their corners. This is what the paper's own output
shows: their draft has 259 vertices / 717 edges, their optimised wrist lattice
(TrussStructure.txt of sim3DMedLab/3D-printed-splints-demo-tutorial) 258 nodes /
715 edges, exactly one degree-2 vertex and its two bars fewer; it has no bar at
the draft's ear tip 54 (faces[400] = (67, 156, 54), 54 in no other face) and
keeps the chord bar 67-156. That ear cannot be kept anyway: its corners are
consecutive on the thumb-hole rim, which turns away from the lattice at every
polyline vertex but one (156, by 5 deg), so three ordered points on it span a
sliver or a triangle inverted over the hole (the best non-inverted ear with its
corners on the rim has q ~ 0.004; kept, faithful q_min is 0.002; dropped, 0.31).
One pass only: dropping a tip can make a chord end a new tip, and repeating
would eat a rim strip triangle by triangle; the paper's counts show one vertex
gone (on its draft one pass leaves no new tip, so a second would change
nothing there). A lone triangle, or the two triangles of a lone diamond, is no
ear (dropping it would orphan vertices). ``default`` mode leaves ``drop_ears``
off: its collapses and flips remove the ear anyway, and dropping it first
measured worse on the paper's draft (q_min 0.79 against 0.82, open area 23.7 %
against 24.3 %).

The support must be a surface that does not fold over itself (as any remesh or
offset surface): its vertex normals decide what "flipped" means.

Closest points are exact. On the support's triangles the default mode asks
libigl's AABB tree; the faithful mode, which also needs to know whether the
point lies inside a triangle or on an edge, and the rim polylines in both modes use
:class:`_Primitives`: candidate support triangles come from a cKDTree over
points sampled on every triangle at most ``s`` apart, and a cached candidate
set is re-queried only when a distance bound can no longer certify it (see
:class:`_Primitives`); splits and collapses carry the cache over, so only new
vertices are queried afresh. Everything in a step is vectorised over vertices/edges.

Never worse (both modes). A state's score is, in this order of importance, its
closed holes (fewer is better), its q_min (higher is better) and its edge-length
CV (lower is better). The input is scored, and so is every checkpoint (default
mode: after the first relaxation, after each split/collapse round, the end;
faithful mode: the end); the best-scoring checkpoint with no more closed holes
and no lower q_min than the input is returned, else the input itself
(:attr:`OptimizeResult.kept` says which). The work is bounded: at most
``max_total_steps`` steps over all phases, and the split/collapse rounds stop
once the lattice has ``max_vertex_growth`` times the input's vertices;
:attr:`OptimizeResult.stop_reason` says why the run ended.

Constants are dimensionless apart from lengths (mm). Defaults (:data:`DEFAULTS`):
``k_s = m = 1``, ``k_v = 1`` (the viscous force cancels the velocity each step, so
the velocity carries no memory: no overshoot, no oscillation; ``k_v < 1`` adds
inertia and, on the paper's draft, made D(t) bounce without saving steps),
``dt = 0.3`` faithful (a step of ``dt^2 k_s / m = 0.09`` times the force, about
``1 / (2 * max degree)``, the largest no-overshoot step for degree-6 to -9 nodes)
and ``dt = 0.45`` default (``dt^2 = 0.2``, DistMesh's own ``deltat``; 0.6 already
chatters), stop at 5 %, caps of 500 / 1000 steps per relaxation. ``max D`` is
taken over the whole run, so in default mode the last relaxation stops once the
moves after the splits/collapses have died down to 5 % of the first ones.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np
import scipy.sparse as sp
from scipy.spatial import cKDTree

from .lattice import Lattice, Surface
from .measure import open_hole_areas, triangle_geometry

MODES = ("faithful", "default")


@dataclass(frozen=True)
class OptimizeConstants:
    """Constants of :func:`optimize` (lengths in mm, time/mass/stiffness dimensionless).

    Attributes:
        c: rest length factor of the faithful scheme (rest = c * mean initial edge length at i).
        k_s: spring stiffness.
        k_v: viscous damping factor, in (0, 1]: the velocity keeps ``1 - k_v`` of itself per step.
        m: vertex mass.
        dt: time step.
        stop_ratio: stop when D(t) / max D falls below this.
        max_steps: step cap of the main run.
        min_steps: never stop by the ratio rule before this many steps.
        target_length_mm: default mode, uniform target strut length h; ``None`` = the longer of
            the draft's mean edge length and the length whose equilateral holes give the
            draft's open-area fraction (so evening the holes never costs ventilation).
        fscale: default mode, DistMesh's L0 / rms(L) (> 1 makes the force repulsive).
        retri_tol: default mode, flip edges when a vertex moved retri_tol * h since the last flips.
        remesh_rounds: default mode, split/collapse rounds before the main run.
        remesh_steps: default mode, relaxation steps after each split/collapse round.
        rim_gap: an interior node never moves closer to a rim bar ab of its triangle than
            rim_gap * |ab| (0.15: that triangle keeps q >= ~0.16).
        drop_ears: before relaxing, drop every ear tip (a rim vertex in exactly one triangle)
            with its triangle, one pass (see "Ear tips" in the module docstring). True in
            ``faithful`` mode (the paper's output is its draft without its ear tip), False in
            ``default`` mode (its own collapses and flips already remove ears).
        max_total_steps: step budget over all phases (the run stops there, reason ``"budget"``).
        max_vertex_growth: default mode, no more split/collapse rounds once the lattice has this
            many times the input's vertices (reason ``"vertex growth"``).
    """

    c: float = 0.5
    k_s: float = 1.0
    k_v: float = 1.0
    m: float = 1.0
    dt: float = 0.3
    stop_ratio: float = 0.05
    max_steps: int = 500
    min_steps: int = 5
    target_length_mm: float | None = None
    fscale: float = 1.2
    retri_tol: float = 0.1
    remesh_rounds: int = 6
    remesh_steps: int = 10
    rim_gap: float = 0.15
    drop_ears: bool = True
    max_total_steps: int = 3000
    max_vertex_growth: float = 2.0


#: Defaults per mode; keyword constants passed to :func:`optimize` override them.
DEFAULTS: dict[str, OptimizeConstants] = {
    "faithful": OptimizeConstants(),
    "default": OptimizeConstants(dt=0.45, max_steps=1000, drop_ears=False),
}


@dataclass(frozen=True, eq=False)
class OptimizeResult:
    """What :func:`optimize` returns.

    Attributes:
        lattice: the optimised lattice (same bar radius and ``surface`` as the input).
        steps: integration steps taken (all phases).
        converged: True when the main run stopped by the D(t) / max D rule, False at the cap.
        history: (steps,) D(t), summed distance all vertices moved in each step, mm.
        mode: ``"faithful"`` or ``"default"``.
        constants: the constants used.
        dropped_vertices: sorted input indices of the ear tips dropped before relaxing
            (``constants.drop_ears``), empty when none. The other vertices keep their order:
            in ``faithful`` mode output vertex ``i`` is input vertex ``source_vertices[i]``
            and the output faces are the input faces less the ears, renumbered.
        kept: ``"final"`` (the end of the run), ``"input"`` (nothing scored better: the
            input is returned unchanged, no ears dropped) or the checkpoint returned.
        limit: ``"budget"`` or ``"vertex growth"`` when that bound stopped the work.
        score_input, score_output: (closed holes, q_min, edge CV) before and after.
    """

    lattice: Lattice
    steps: int
    converged: bool
    history: np.ndarray
    mode: str
    constants: OptimizeConstants
    dropped_vertices: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    kept: str = "final"  # which state was returned: "final", "input" or a checkpoint's name
    limit: str = ""  # "budget" or "vertex growth" when a bound ended the work early
    score_input: tuple = ()  # (closed holes, q_min, edge CV) of the input
    score_output: tuple = ()  # ... of the returned lattice

    @property
    def stop_reason(self) -> str:
        """Why the run ended: ``ratio`` (converged), ``cap`` (max_steps), or a bound."""
        return self.limit or ("ratio" if self.converged else "cap")

    @property
    def ears_dropped(self) -> int:
        """How many ear tips (vertices, each with its one triangle) were dropped."""
        return len(self.dropped_vertices)

    @property
    def source_vertices(self) -> np.ndarray | None:
        """``faithful`` mode: the input index of each output vertex; ``None`` in ``default`` mode."""
        if self.mode != "faithful":
            return None
        n = len(self.lattice.vertices) + len(self.dropped_vertices)
        return np.delete(np.arange(n), self.dropped_vertices)


# --------------------------------------------------------------------------- closest points


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.einsum("ij,ij->i", a, b)


def _unit(a: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(a, axis=-1, keepdims=True)
    return a / np.where(n > 0, n, 1.0)


def _closest_on_segments(p: np.ndarray, o: np.ndarray, e: np.ndarray, ee: np.ndarray):
    """Closest points of segments ``o + t e`` (t in [0, 1]) to ``p``: (point, t, squared distance)."""
    t = np.clip(_dot(p - o, e) / np.where(ee > 0, ee, 1.0), 0.0, 1.0)
    q = o + t[:, None] * e
    return q, t, _dot(p - q, p - q)


class _Primitives:
    """Exact closest points to a set of triangles (or segments), with cached candidate sets.

    Each primitive T has a bounding sphere (centre c_T, radius R_T), so
    ``|p - c_T| - R_T`` is a lower bound of its distance to p. For a vertex at
    p0 with an upper bound u of its distance to the set (the distance to the
    primitive of the nearest centre), the candidates are all T with
    ``|p0 - c_T| - R_T <= u + margin`` (a cKDTree ball query). While the vertex
    stays within ``margin / 2`` of p0 no other primitive can be nearer than the
    best candidate, so the closest point found is exact; only vertices that
    drifted further are re-queried.
    """

    def __init__(self, vertices: np.ndarray, prims: np.ndarray, group: np.ndarray | None = None):
        self.kind = prims.shape[1]  # 3 triangles, 2 segments
        # Optional group per primitive (rim loop id): a query point only sees its own group.
        self.group = np.zeros(len(prims), np.int64) if group is None else group
        self.group_first = {int(g): int(np.flatnonzero(self.group == g)[0]) for g in np.unique(self.group)}
        pts = vertices[prims]
        self.o = pts[:, 0]
        self.e1 = pts[:, 1] - pts[:, 0]
        self.d00 = _dot(self.e1, self.e1)
        if self.kind == 3:
            self.e2 = pts[:, 2] - pts[:, 0]
            self.e3 = pts[:, 2] - pts[:, 1]
            self.normal = _unit(np.cross(self.e1, self.e2))
            self.d01 = _dot(self.e1, self.e2)
            self.d11 = _dot(self.e2, self.e2)
            den = self.d00 * self.d11 - self.d01**2
            self.inv = np.where(den > 0, 1.0 / np.where(den > 0, den, 1.0), 0.0)
            self.ee3 = _dot(self.e3, self.e3)
            size = np.sqrt(np.maximum.reduce([self.d00, self.d11, self.ee3]))
        else:
            self.tangent = _unit(self.e1)
            size = np.sqrt(self.d00)
        # Bounding sphere about the centroid (not minimal, but cheap and safe).
        self.centre = pts.mean(1)
        self.radius = np.linalg.norm(pts - self.centre[:, None], axis=2).max(1)
        self.r_max = float(self.radius.max())
        self.margin = 0.25 * float(max(np.median(size), 1e-9))
        self.tree = cKDTree(self.centre)

    def _pairs(self, p: np.ndarray, t: np.ndarray):
        """Closest point of primitive t[i] to p[i]: (point, squared dist, region, param).

        Region: 0 inside the triangle (segment), 1 on a triangle edge, 2 at a vertex.
        ``param`` is the segment parameter of the closest edge point (or of the segment).
        """
        o, e1 = self.o[t], self.e1[t]
        if self.kind == 2:
            q, tt, d2 = _closest_on_segments(p, o, e1, self.d00[t])
            return q, d2, np.where((tt > 0) & (tt < 1), 0, 2), tt
        e2 = self.e2[t]
        ap = p - o
        d1, d2_ = _dot(e1, ap), _dot(e2, ap)
        v = (self.d11[t] * d1 - self.d01[t] * d2_) * self.inv[t]
        w = (self.d00[t] * d2_ - self.d01[t] * d1) * self.inv[t]
        inside = (v > 0) & (w > 0) & (v + w < 1)
        q = o + v[:, None] * e1 + w[:, None] * e2
        t_edge = np.zeros(len(p))
        out = np.flatnonzero(~inside)  # edge tests only where the plane projection falls outside
        if len(out):
            po, oo, a1, a2, tt = p[out], o[out], e1[out], e2[out], t[out]
            qa, ta, da = _closest_on_segments(po, oo, a1, self.d00[tt])
            qb, tb, db = _closest_on_segments(po, oo, a2, self.d11[tt])
            qc, tc, dc = _closest_on_segments(po, oo + a1, self.e3[tt], self.ee3[tt])
            which = np.argmin(np.stack([da, db, dc], 1), 1)
            rows = np.arange(len(out))
            q[out] = np.stack([qa, qb, qc], 1)[rows, which]
            t_edge[out] = np.stack([ta, tb, tc], 1)[rows, which]
        d = p - q
        region = np.where(inside, 0, np.where((t_edge > 0) & (t_edge < 1), 1, 2))
        return q, _dot(d, d), region, t_edge

    def _candidates(self, p: np.ndarray, g: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Candidate pairs (point index, primitive of the point's group g) for points p, sorted by point."""
        # Upper bound: the nearest centre of the point's own group among the 8 nearest
        # centres, else any primitive of that group (still a valid, if loose, bound).
        kq = min(8, len(self.centre))
        _, near = self.tree.query(p, k=kq)
        near = near.reshape(len(p), kq)
        same = self.group[near] == g[:, None]
        fallback = np.array([self.group_first[int(i)] for i in g], np.int64) if not same[:, 0].all() else 0
        near = np.where(same.any(1), near[np.arange(len(p)), np.argmax(same, 1)], fallback)
        upper = np.sqrt(self._pairs(p, near)[1])
        balls = self.tree.query_ball_point(p, upper + self.margin + self.r_max)
        counts = np.fromiter((len(b) for b in balls), np.int64, len(balls))
        prim = np.fromiter(itertools.chain.from_iterable(balls), np.int64, int(counts.sum()))
        pt = np.repeat(np.arange(len(p)), counts)
        lower = np.linalg.norm(p[pt] - self.centre[prim], axis=1) - self.radius[prim]
        keep = (lower <= upper[pt] + self.margin) & (self.group[prim] == g[pt])
        return pt[keep], prim[keep]

    def closest(self, p: np.ndarray, cache: dict | None = None, group: np.ndarray | None = None):
        """Exact closest points to ``p`` (n, 3): (point, primitive, region, param).

        ``cache`` (a dict, updated in place) keeps candidate sets between calls
        for the same vertex set; pass a fresh dict when the vertex set changes.
        """
        n = len(p)
        group = np.zeros(n, np.int64) if group is None else group
        if cache is None:
            cache = {}
        if cache.get("n") != n:
            cache.update(n=n, p0=np.full((n, 3), np.inf), pt=np.zeros(0, np.int64), prim=np.zeros(0, np.int64))
        stale = ~(np.linalg.norm(p - cache["p0"], axis=1) <= 0.5 * self.margin)
        if stale.any():
            ids = np.flatnonzero(stale)
            pt_new, prim_new = self._candidates(p[ids], group[ids])
            keep = ~stale[cache["pt"]]
            pt = np.concatenate([cache["pt"][keep], ids[pt_new]])
            prim = np.concatenate([cache["prim"][keep], prim_new])
            order = np.argsort(pt, kind="stable")
            cache["pt"], cache["prim"] = pt[order], prim[order]
            cache["p0"][ids] = p[ids]
            cache.pop("best", None)
        pt, prim = cache["pt"], cache["prim"]
        # Fast path: the exact distance to each point's previous best primitive bounds the
        # answer; a candidate needs the exact test only if a cheap lower bound of its
        # distance (bounding sphere, and for a triangle its plane) is below that.
        best = cache.get("best")
        if best is None or len(best) != n:
            best = prim[np.searchsorted(pt, np.arange(n))]
        q, d2, region, prm = self._pairs(p, best)
        pp = p[pt]
        lower = np.linalg.norm(pp - self.centre[prim], axis=1) - self.radius[prim]
        if self.kind == 3:
            lower = np.maximum(lower, np.abs(_dot(pp - self.o[prim], self.normal[prim])))
        need = np.flatnonzero((lower * np.abs(lower) < d2[pt]) & (prim != best[pt]))
        if len(need):
            qn, dn, rn, pn = self._pairs(pp[need], prim[need])
            order = np.lexsort((dn, pt[need]))  # per point, least distance first (deterministic)
            ptn = pt[need][order]
            first = order[np.r_[True, ptn[1:] != ptn[:-1]]]
            win = pt[need][first]
            better = dn[first] < d2[win]
            win, first = win[better], first[better]
            q[win], d2[win], region[win], prm[win] = qn[first], dn[first], rn[first], pn[first]
            best = best.copy()
            best[win] = prim[need][first]
        cache["best"] = best
        return q, best, region, prm


class _Constraint:
    """The support surface and its rim polylines; projects positions, forces and velocities."""

    def __init__(self, support: Surface, lattice_vertices: np.ndarray, lattice: Lattice, smooth: bool):
        self.tris = _Primitives(support.vertices, support.faces)
        self.smooth = smooth
        self.faces = np.ascontiguousarray(support.faces, np.int64)
        self.support = support
        fn = np.cross(self.tris.e1, self.tris.e2)  # area-weighted face normals
        vn = np.stack([np.bincount(support.faces.ravel(), np.repeat(fn[:, c], 3), len(support.vertices))
                       for c in range(3)], 1)
        self.vnormal = _unit(vn)
        loops = support.boundary_loops
        self.n_loops = len(loops)
        self.rim = None
        if loops:
            segs = np.concatenate([np.stack([lp, np.roll(lp, -1)], 1) for lp in loops])
            seg_loop = np.repeat(np.arange(len(loops)), [len(lp) for lp in loops])
            self.rim = _Primitives(support.vertices, segs, seg_loop)
            # Per segment: the previous and next segment of its loop, and the unit tangent at
            # each segment's start vertex (bisector of the two segments meeting there).
            start = np.concatenate([[0], np.cumsum([len(lp) for lp in loops])[:-1]])
            idx = np.arange(len(segs))
            local = idx - start[seg_loop]
            size = np.array([len(lp) for lp in loops])[seg_loop]
            self.seg_next = start[seg_loop] + (local + 1) % size
            seg_prev = start[seg_loop] + (local - 1) % size
            self.start_tangent = _unit(self.rim.tangent + self.rim.tangent[seg_prev])
        # Tie every lattice rim loop to the support loop nearest to it (majority vote).
        self.loop_of = np.full(len(lattice_vertices), -1, np.int64)
        if self.rim is not None:
            for lp in lattice.boundary_loops:  # a few loops
                d = np.stack([np.linalg.norm(self.rim.closest(lattice_vertices[lp], None, np.full(len(lp), g))[0]
                                             - lattice_vertices[lp], axis=1) for g in range(self.n_loops)], 1)
                self.loop_of[lp] = np.bincount(np.argmin(d, 1), minlength=self.n_loops).argmax()
        self.cache: dict = {}
        self.rim_cache: dict = {}

    def reset(self, loop_of: np.ndarray, old_ids: np.ndarray) -> None:
        """New vertex set after a topology change: new rim ties, caches carried over.

        ``old_ids[i]`` is the previous index of vertex ``i`` (-1 for a new vertex).
        Surviving vertices keep their cached support candidates (still exact: a
        moved vertex is re-queried by the usual drift test), so a split or
        collapse costs queries for the new vertices only. The small rim cache,
        indexed by position among rim vertices, is simply rebuilt.
        """
        self.loop_of = loop_of
        c = self.cache
        if c.get("n") is not None:
            new_of_old = np.full(c["n"], -1, np.int64)
            kept = np.flatnonzero(old_ids >= 0)
            new_of_old[old_ids[kept]] = kept
            p0 = np.full((len(old_ids), 3), np.inf)
            p0[kept] = c["p0"][old_ids[kept]]
            pt = new_of_old[c["pt"]]
            keep = pt >= 0
            order = np.argsort(pt[keep], kind="stable")
            self.cache = {"n": len(old_ids), "p0": p0, "pt": pt[keep][order], "prim": c["prim"][keep][order]}
        self.rim_cache = {}

    def project(self, x: np.ndarray):
        """Closest constrained positions to x: (positions, face normal, holds_in_plane, rim tangent).

        ``holds_in_plane`` is True where the closest point is inside a support
        triangle (force and velocity get projected onto its plane); the rim
        tangent is zero off the rim.
        """
        if self.smooth:
            # libigl's AABB tree (the support's own, built once): the same exact closest points, several
            # times faster than the candidate sets below, which the paper's mode keeps for its region codes.
            _, face, q = self.support.closest(x)
        else:
            q, face, region, _ = self.tris.closest(x, self.cache)
        if self.smooth:
            # Normal interpolated from the support's vertex normals at the closest point: it
            # varies continuously across support edges, so a vertex resting on a ridge does
            # not chatter between two face planes.
            tr = self.tris
            aq = q - tr.o[face]
            d1, d2 = _dot(tr.e1[face], aq), _dot(tr.e2[face], aq)
            bv = (tr.d11[face] * d1 - tr.d01[face] * d2) * tr.inv[face]
            bw = (tr.d00[face] * d2 - tr.d01[face] * d1) * tr.inv[face]
            fv = self.faces[face]
            normal = _unit((1 - bv - bw)[:, None] * self.vnormal[fv[:, 0]] + bv[:, None] * self.vnormal[fv[:, 1]]
                           + bw[:, None] * self.vnormal[fv[:, 2]])
            in_plane = np.ones(len(x), bool)
        else:  # the paper: the holding triangle's plane, nothing on an edge or vertex
            normal = self.tris.normal[face]
            in_plane = region == 0
        tangent = np.zeros_like(x)
        ids = np.flatnonzero(self.loop_of >= 0)
        if len(ids):
            qk, seg, _, t = self.rim.closest(x[ids], self.rim_cache, self.loop_of[ids])
            # Tangent interpolated between the polyline's vertex tangents (bisectors), so the
            # rim force varies continuously past a polyline corner (no chatter there).
            tg = _unit((1 - t)[:, None] * self.start_tangent[seg] + t[:, None] * self.start_tangent[self.seg_next[seg]])
            q[ids], tangent[ids] = qk, tg
        return q, normal, in_plane, tangent


# --------------------------------------------------------------------------- topology helpers


def _edges(faces: np.ndarray, n: int) -> np.ndarray:
    """Unique sorted undirected edges (k, 2) of ``faces``."""
    e = faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
    key = np.sort(np.minimum(e[:, 0], e[:, 1]) * n + np.maximum(e[:, 0], e[:, 1]))
    key = key[np.r_[True, key[1:] != key[:-1]]]  # unique by sort (faster than np.unique's hash here)
    return np.stack([key // n, key % n], 1)


def _half_edges(faces: np.ndarray, n: int):
    """Half-edges of ``faces``: (tail, head, face, local index k, undirected key)."""
    tail = faces.ravel()
    head = faces[:, [1, 2, 0]].ravel()
    fid = np.repeat(np.arange(len(faces)), 3)
    loc = np.tile(np.arange(3), len(faces))
    key = np.minimum(tail, head) * n + np.maximum(tail, head)
    return tail, head, fid, loc, key


def _interior_pairs(faces: np.ndarray, n: int):
    """Interior edges with both faces: (a, b, f1, k1, f2, k2); f1 holds a->b, f2 holds b->a."""
    tail, head, fid, loc, key = _half_edges(faces, n)
    order = np.argsort(key, kind="stable")
    ks = key[order]
    first = np.flatnonzero((ks[:-1] == ks[1:]))
    h1, h2 = order[first], order[first + 1]
    return tail[h1], head[h1], fid[h1], loc[h1], fid[h2], loc[h2]


def _rim_apexes(faces: np.ndarray, rim: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rim bars and their interior apexes: (a, b, c) per face (a, b, c) whose bar a->b is on the rim.

    The winding puts c on the left of a->b seen from outside, so ``normal x (b - a)``
    points from the bar into the lattice.
    """
    n = len(rim)
    tail, head, fid, loc, key = _half_edges(faces, n)
    uk, cnt = np.unique(key, return_counts=True)
    rim_bar = cnt[np.searchsorted(uk, key)] == 1
    apex = faces[fid, (loc + 2) % 3]
    sel = rim_bar & (rim[apex] < 0)
    return tail[sel], head[sel], apex[sel]


def _ear_tips(faces: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Ear tips of ``faces`` (n vertices): (tip vertices, their triangles), sorted by tip.

    An ear tip is a vertex in exactly one triangle (so both its edges are rim bars)
    whose third edge, the chord, is shared with another triangle: dropping the tip
    and its triangle moves the rim onto the chord and leaves the mesh manifold with
    the same rims. A lone triangle (all three edges on the rim) is no ear, nor are the
    two triangles of a lone diamond (two ears on one chord).
    """
    count = np.bincount(faces.ravel(), minlength=n)
    lone = count[faces] == 1
    fid = np.flatnonzero(lone.sum(1) == 1)  # two lone corners: a lone triangle
    f = faces[fid]
    rows = np.arange(len(f))
    k = np.argmax(lone[fid], 1)  # the tip's corner
    a, b = f[rows, (k + 1) % 3], f[rows, (k + 2) % 3]
    key = _half_edges(faces, n)[4]
    ukey, cnt = np.unique(key, return_counts=True)
    chord = np.minimum(a, b) * n + np.maximum(a, b)
    uc, cc = np.unique(chord, return_counts=True)
    shared = (cnt[np.searchsorted(ukey, chord)] == 2) & (cc[np.searchsorted(uc, chord)] == 1)
    tips, ears = f[rows, k][shared], fid[shared]
    order = np.argsort(tips, kind="stable")
    return tips[order], ears[order]


def _drop_ears(x: np.ndarray, faces: np.ndarray):
    """One pass of ear-tip removal: (x, faces, dropped input indices); order of the rest kept."""
    tips, ears = _ear_tips(faces, len(x))
    if len(tips) == 0:
        return x, faces, tips
    keep_f = np.ones(len(faces), bool)
    keep_f[ears] = False
    alive = np.ones(len(x), bool)
    alive[tips] = False
    renum = np.cumsum(alive) - 1
    return x[alive], renum[faces[keep_f]], tips


def _face_normals(x: np.ndarray, faces: np.ndarray) -> np.ndarray:
    p = x[faces]
    return np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])


def _faces_ok(x: np.ndarray, faces: np.ndarray, vnormal: np.ndarray, min_cos: float = 0.3) -> np.ndarray:
    """Faces whose normal agrees with the surface normal at their vertices (not flipped, not a sliver)."""
    nf = _unit(_face_normals(x, faces))
    ref = _unit(vnormal[faces].sum(1))
    return _dot(nf, ref) > min_cos


def _adjacency(edges: np.ndarray, n: int) -> sp.csr_matrix:
    a = sp.coo_matrix((np.ones(2 * len(edges)), (edges.ravel(), edges[:, ::-1].ravel())), shape=(n, n))
    return a.tocsr()


def _flip_delaunay(x: np.ndarray, faces: np.ndarray, vnormal: np.ndarray, rounds: int = 20) -> np.ndarray:
    """Flip interior edges whose opposite angles sum to more than pi, in independent batches.

    A flip is taken only if the new diagonal is not an edge yet and both new
    triangles agree with the surface normal; a face takes part in at most one
    flip per batch, chosen by the largest angle excess.
    """
    n = len(x)
    for _ in range(rounds):
        a, b, f1, k1, f2, k2 = _interior_pairs(faces, n)
        c = faces[f1, (k1 + 2) % 3]
        d = faces[f2, (k2 + 2) % 3]

        def angle(p, q, r):  # angle at p of triangle p, q, r
            u, v = _unit(x[q] - x[p]), _unit(x[r] - x[p])
            return np.arccos(np.clip(_dot(u, v), -1.0, 1.0))

        excess = angle(c, a, b) + angle(d, a, b) - np.pi
        cand = np.flatnonzero((excess > 1e-9) & (c != d))
        if len(cand) == 0:
            break
        # New diagonal must not exist already (would make a non-manifold edge).
        ekey = _edges(faces, n)
        ekey = ekey[:, 0] * n + ekey[:, 1]
        ckey = np.minimum(c[cand], d[cand]) * n + np.maximum(c[cand], d[cand])
        cand = cand[~np.isin(ckey, ekey)]
        new1 = np.stack([a[cand], d[cand], c[cand]], 1)
        new2 = np.stack([d[cand], b[cand], c[cand]], 1)
        ok = _faces_ok(x, new1, vnormal) & _faces_ok(x, new2, vnormal)
        cand = cand[ok]
        if len(cand) == 0:
            break
        # One flip per face: keep a flip only if it has the largest excess on both its faces.
        prio = np.full(len(faces), -np.inf)
        np.maximum.at(prio, f1[cand], excess[cand])
        np.maximum.at(prio, f2[cand], excess[cand])
        take = cand[(prio[f1[cand]] == excess[cand]) & (prio[f2[cand]] == excess[cand])]
        # Ties: keep the first flip per face.
        _, first1 = np.unique(f1[take], return_index=True)
        take = take[np.sort(first1)]
        _, first2 = np.unique(f2[take], return_index=True)
        take = take[np.sort(first2)]
        used = np.concatenate([f1[take], f2[take]])
        if len(np.unique(used)) != len(used):  # a face both f1 and f2 of two flips
            seen = np.zeros(len(faces), bool)
            keep = []
            for t in take:  # tiny residue of ties
                if not seen[f1[t]] and not seen[f2[t]]:
                    seen[f1[t]] = seen[f2[t]] = True
                    keep.append(t)
            take = np.array(keep, np.int64)
        faces = faces.copy()
        faces[f1[take]] = np.stack([a[take], d[take], c[take]], 1)
        faces[f2[take]] = np.stack([d[take], b[take], c[take]], 1)
    return faces


def _split_long(x, faces, rim, thr, con: _Constraint):
    """Split edges longer than ``thr`` mm at their projected midpoints (at most one per face)."""
    n = len(x)
    tail, head, fid, loc, key = _half_edges(faces, n)
    length = np.linalg.norm(x[head] - x[tail], axis=1)
    longest = np.full(len(faces), -1.0)
    np.maximum.at(longest, fid, np.where(length > thr, length, -1.0))
    # Every face takes the split of its longest edge; an edge splits when it is the
    # longest of all its faces (ties broken by key), so each face splits at most once.
    best_key = np.full(len(faces), -1, np.int64)
    is_max = (length == longest[fid]) & (length > thr)
    np.maximum.at(best_key, fid[is_max], key[is_max])
    chosen = is_max & (best_key[fid] == key)
    keys_chosen = np.unique(key[chosen])
    # An edge qualifies only if every face holding it chose it.
    holds = np.isin(key, keys_chosen)
    bad_keys = np.unique(key[holds & ~chosen])
    keys = keys_chosen[~np.isin(keys_chosen, bad_keys)]
    if len(keys) == 0:
        return x, faces, rim, 0
    a, b = keys // n, keys % n
    mid = 0.5 * (x[a] + x[b])
    # A boundary edge (one face) gets its midpoint on the rim; others on the surface.
    count = np.bincount(np.searchsorted(np.unique(key), key), minlength=len(np.unique(key)))
    boundary = count[np.searchsorted(np.unique(key), keys)] == 1
    new_rim = np.where(boundary, rim[a], -1)
    new_ids = n + np.arange(len(keys))
    x = np.concatenate([x, mid])
    rim = np.concatenate([rim, new_rim])
    # Rewrite faces: face (p, q, r) with split edge p->q becomes (p, m, r), (m, q, r).
    sel = np.flatnonzero(np.isin(key, keys))
    m = new_ids[np.searchsorted(keys, key[sel])]
    f, k = fid[sel], loc[sel]
    p, q, r = faces[f, k], faces[f, (k + 1) % 3], faces[f, (k + 2) % 3]
    faces = faces.copy()
    faces[f] = np.stack([p, m, r], 1)
    faces = np.concatenate([faces, np.stack([m, q, r], 1)])
    con.reset(rim, np.r_[np.arange(n), np.full(len(keys), -1)])
    x = con.project(x)[0]
    return x, faces, rim, len(keys)


def _collapse_short(x, faces, rim, thr, max_len, con: _Constraint, vnormal):
    """Collapse edges shorter than ``thr`` mm, in batches of edges whose ends are >= 2 edges apart.

    Both ends interior: to the projected midpoint; one on the rim: onto the rim
    vertex; a rim edge: to its midpoint on the rim. An edge joining two rim
    vertices across the interior is never collapsed (it would pinch the patch).
    The link condition keeps the surface manifold; a collapse is dropped if it
    would flip a triangle or make an edge longer than ``max_len`` mm.
    """
    n = len(x)
    edges = _edges(faces, n)
    a, b = edges.T
    length = np.linalg.norm(x[b] - x[a], axis=1)
    tail, head, fid, loc, key = _half_edges(faces, n)
    ukey, cnt = np.unique(key, return_counts=True)
    boundary_edge = cnt[np.searchsorted(ukey, a * n + b)] == 1
    ra, rb = rim[a] >= 0, rim[b] >= 0
    allowed = (length < thr) & ~(ra & rb & ~boundary_edge)
    cand = np.flatnonzero(allowed)
    if len(cand) == 0:
        return x, faces, rim, 0
    # Independent set: an edge wins if it is the shortest candidate within one edge of both ends.
    rank = np.full(len(edges), np.inf)
    rank[cand] = np.argsort(np.argsort(length[cand], kind="stable"), kind="stable")
    vmin = np.full(n, np.inf)
    np.minimum.at(vmin, a[cand], rank[cand])
    np.minimum.at(vmin, b[cand], rank[cand])
    vmin2 = vmin.copy()
    np.minimum.at(vmin2, a, vmin[b])
    np.minimum.at(vmin2, b, vmin[a])
    cand = cand[(vmin2[a[cand]] == rank[cand]) & (vmin2[b[cand]] == rank[cand])]
    # Link condition: ends share exactly 2 neighbours (1 on a boundary edge).
    adj = _adjacency(edges, n)
    common = np.asarray(adj[a[cand]].multiply(adj[b[cand]]).sum(1)).ravel()
    cand = cand[common == np.where(boundary_edge[cand], 1, 2)]
    if len(cand) == 0:
        return x, faces, rim, 0
    ca, cb = a[cand], b[cand]
    # Keep the rim vertex when exactly one end is on the rim (make it `keep`).
    swap = (rim[cb] >= 0) & (rim[ca] < 0)
    keep, gone = np.where(swap, cb, ca), np.where(swap, ca, cb)
    target = np.where(((rim[keep] >= 0) & (rim[gone] < 0))[:, None], x[keep], 0.5 * (x[keep] + x[gone]))
    # Trial: apply all (they are independent), then keep only the collapses whose faces are fine.
    y = x.copy()
    y[keep] = target
    remap = np.arange(n)
    remap[gone] = keep
    new_faces = remap[faces]
    alive = (new_faces[:, 0] != new_faces[:, 1]) & (new_faces[:, 1] != new_faces[:, 2]) & \
        (new_faces[:, 2] != new_faces[:, 0])
    owner = np.full(n, -1)
    owner[keep] = np.arange(len(keep))
    face_owner = owner[new_faces].max(1)  # the collapse that touched this face, if any
    good = _faces_ok(y, new_faces, vnormal)
    p = y[new_faces]
    too_long = np.linalg.norm(p - np.roll(p, 1, axis=1), axis=2).max(1) > max_len
    bad = alive & (face_owner >= 0) & (~good | too_long)
    reject = np.zeros(len(keep), bool)
    reject[face_owner[bad]] = True
    keep, gone, target = keep[~reject], gone[~reject], target[~reject]
    if len(keep) == 0:
        return x, faces, rim, 0
    x = x.copy()
    x[keep] = target
    remap = np.arange(n)
    remap[gone] = keep
    faces = remap[faces]
    faces = faces[(faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) & (faces[:, 2] != faces[:, 0])]
    # Drop the collapsed vertices and renumber (order kept: deterministic).
    alive_v = np.ones(n, bool)
    alive_v[gone] = False
    renum = np.cumsum(alive_v) - 1
    x, rim, faces = x[alive_v], rim[alive_v], renum[faces]
    con.reset(rim, np.flatnonzero(alive_v))
    x = con.project(x)[0]
    return x, faces, rim, len(keep)


# --------------------------------------------------------------------------- the optimiser


def _target_length(lattice: Lattice) -> float:
    """Default h: the draft's mean edge length, or longer if that is needed to keep its open area."""
    area = triangle_geometry(lattice.vertices, lattice.faces)[0].sum()
    frac = open_hole_areas(lattice.vertices, lattice.faces, lattice.bar_radius_mm).sum() / area
    # Equilateral triangle of side L: inradius L / (2 sqrt 3), open fraction (1 - r / rho)^2.
    keep_open = 2.0 * np.sqrt(3.0) * lattice.bar_radius_mm / (1.0 - np.sqrt(min(frac, 0.81)))
    return float(max(lattice.edge_lengths.mean(), keep_open))


def score(vertices: np.ndarray, faces: np.ndarray, bar_radius_mm: float) -> tuple[int, float, float]:
    """(closed holes, q_min, edge-length CV) of a lattice state; see "Never worse"."""
    _, rho, big_r = triangle_geometry(vertices, faces)
    q = np.where(np.isfinite(big_r), 2.0 * rho / big_r, 0.0)
    e = _edges(faces, len(vertices))
    length = np.linalg.norm(vertices[e[:, 1]] - vertices[e[:, 0]], axis=1)
    return int(np.count_nonzero(rho <= bar_radius_mm)), float(q.min()), float(length.std() / length.mean())


def _better(a: tuple, b: tuple) -> bool:
    """Score ``a`` strictly better than ``b``: fewer closed holes, then higher q_min, then lower CV."""
    return (a[0], -a[1], a[2]) < (b[0], -b[1], b[2])


def optimize(lattice: Lattice, mode: str = "default", **constants: Any) -> OptimizeResult:
    """Optimise ``lattice`` on its support surface; see the module docstring for the scheme.

    Args:
        lattice: the draft lattice (mm). Its ``support`` is the constraint surface.
        mode: ``"faithful"`` (the paper's scheme, connectivity unchanged but for dropped ear tips) or
            ``"default"`` (DistMesh-style, uniform target length, edge flips,
            split/collapse; best measures).
        **constants: overrides of :class:`OptimizeConstants` fields (defaults per mode in
            :data:`DEFAULTS`).

    Returns:
        :class:`OptimizeResult`. Deterministic: the same input gives identical output.
    """
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    names = {f.name for f in fields(OptimizeConstants)}
    unknown = set(constants) - names
    if unknown:
        raise TypeError(f"unknown optimiser constants: {sorted(unknown)}")
    base = DEFAULTS[mode]
    k = OptimizeConstants(**{**{f: getattr(base, f) for f in names}, **constants})
    if not (0 < k.k_v <= 1 and k.dt > 0 and k.m > 0 and k.k_s > 0):
        raise ValueError("need 0 < k_v <= 1 and dt, m, k_s > 0")

    faithful = mode == "faithful"
    support = lattice.support  # frozen: for a file lattice, the draft's own triangles
    x = lattice.vertices.copy()
    faces = lattice.faces.copy()
    dropped = np.zeros(0, np.int64)
    work = lattice
    if k.drop_ears:  # one pass; the support keeps the ears (their rim arcs stay the rim)
        x, faces, dropped = _drop_ears(x, faces)
        if len(dropped):
            work = Lattice(x, faces, lattice.bar_radius_mm, lattice.surface)
    con = _Constraint(support, x, work, smooth=not faithful)
    rim = con.loop_of.copy()  # support rim loop id per vertex, -1 inside
    x, normal, in_plane, tangent = con.project(x)
    edges = _edges(faces, len(x))
    if faithful:
        length = np.linalg.norm(x[edges[:, 1]] - x[edges[:, 0]], axis=1)
        deg = np.bincount(edges.ravel(), minlength=len(x))
        rest = k.c * np.bincount(edges.ravel(), np.repeat(length, 2), len(x)) / np.maximum(deg, 1)
    h = k.target_length_mm if k.target_length_mm is not None else _target_length(lattice)
    history: list[float] = []
    r = lattice.bar_radius_mm
    score_in = score(lattice.vertices, lattice.faces, r)
    best: dict[str, Any] = {"score": score_in, "state": None, "name": "input"}
    limit = ""

    def checkpoint(x, faces, name):
        """Keep (x, faces) when it is admissible (no more closed holes, no lower q_min than
        the input) and scores better than the best so far."""
        sc = score(x, faces, r)
        if sc[0] <= score_in[0] and sc[1] >= score_in[1] and _better(sc, best["score"]):
            best.update(score=sc, state=(x.copy(), faces.copy()), name=name)

    def result(converged):
        if best["state"] is None:  # nothing beat the input: return it unchanged
            return OptimizeResult(lattice, len(history), converged, np.asarray(history), mode, k,
                                  np.zeros(0, np.int64), "input", limit, score_in, score_in)
        x, faces = best["state"]
        if faithful:
            out = lattice.with_vertices(x) if len(dropped) == 0 else lattice.with_faces(x, faces)
        else:
            out = lattice.with_faces(x, faces)
        return OptimizeResult(out, len(history), converged, np.asarray(history), mode, k, dropped,
                              best["name"], limit, score_in, best["score"])

    def step(x, v, normal, in_plane, tangent, edges, ears):
        i, j = edges.T
        d = x[j] - x[i]
        L = np.linalg.norm(d, axis=1)
        u = d / np.maximum(L, 1e-12)[:, None]
        n = len(x)
        if faithful:  # Hooke, per-vertex rest length: stretched springs pull the ends together
            fi = k.k_s * (L - rest[i])
            fj = k.k_s * (L - rest[j])
            wi, wj = fi[:, None] * u, -fj[:, None] * u
        else:  # DistMesh: repulsive only, L0 = fscale * rms(L)
            L0 = k.fscale * np.sqrt(np.mean(L**2))
            f = k.k_s * np.maximum(L0 - L, 0.0)
            wi, wj = -f[:, None] * u, f[:, None] * u
        F = np.stack([np.bincount(i, wi[:, c], n) + np.bincount(j, wj[:, c], n) for c in range(3)], 1)
        plane = in_plane if faithful else np.ones(n, bool)
        F = np.where(plane[:, None], F - _dot(F, normal)[:, None] * normal, F)
        on_rim = (rim >= 0)[:, None]
        F = np.where(on_rim, _dot(F, tangent)[:, None] * tangent, F)
        v = (1.0 - k.k_v) * v + k.dt * F / k.m
        x_new, normal_new, in_plane, tangent = con.project(x + v * k.dt)
        # Interior nodes stay off the rim: a node whose move would bring it closer than
        # rim_gap * |ab| to a rim bar ab of its triangle keeps its place (it would flatten
        # that triangle; DistMesh's outward push drives nodes there, and no flip can help).
        a, b, c = ears
        if len(c):
            height_new = _dot(x_new[c] - x_new[a], _unit(np.cross(normal_new[c], x_new[b] - x_new[a])))
            height_old = _dot(x[c] - x[a], _unit(np.cross(normal[c], x[b] - x[a])))
            hold = c[(height_new < k.rim_gap * np.linalg.norm(x_new[b] - x_new[a], axis=1))
                     & (height_new < height_old)]
            if len(hold):
                x_new[hold], normal_new[hold], v[hold] = x[hold], normal[hold], 0.0
        normal = normal_new
        v = np.where((in_plane if faithful else np.ones(n, bool))[:, None],
                     v - _dot(v, normal)[:, None] * normal, v)
        v = np.where(on_rim, _dot(v, tangent)[:, None] * tangent, v)
        history.append(float(np.linalg.norm(x_new - x, axis=1).sum()))
        return x_new, v, normal, in_plane, tangent

    def relax(x, faces, max_steps, stop=True):
        """Mass-spring steps until D(t) / max D < stop_ratio (default mode: with flips)."""
        nonlocal limit
        budget = k.max_total_steps - len(history)
        if max_steps > budget:
            max_steps = max(budget, 0)
            limit = "budget"
        v = np.zeros_like(x)
        x, normal, in_plane, tangent = con.project(x)
        edges = _edges(faces, len(x))
        ears = _rim_apexes(faces, rim)
        x_flip = x.copy()
        for t in range(max_steps):
            x, v, normal, in_plane, tangent = step(x, v, normal, in_plane, tangent, edges, ears)
            if not faithful and np.linalg.norm(x - x_flip, axis=1).max() > k.retri_tol * h:
                faces = _flip_delaunay(x, faces, normal)
                edges = _edges(faces, len(x))
                ears = _rim_apexes(faces, rim)
                x_flip = x.copy()
            # The paper's rule: D(t) against the largest D of the whole run (all phases).
            if stop and t + 1 >= k.min_steps and history[-1] < k.stop_ratio * max(history):
                return x, faces, True
        return x, faces, False

    if faithful:
        x, faces, converged = relax(x, faces, k.max_steps)
        checkpoint(x, faces, "final")
        return result(converged)
    # Default mode, DistMesh-like: the target length h fixes the vertex count (faces of an
    # equilateral mesh of side h covering the area); relax with flips, then collapse the
    # shortest / split the longest edges towards that count (and every edge into
    # [4/5 h, 4/3 h]), relaxing after each round; the last relaxation has the stop rule.
    lo, hi = 0.8 * h, 4.0 / 3.0 * h
    x, faces, converged = relax(x, faces, k.max_steps)
    checkpoint(x, faces, "relaxed")
    for round_ in range(k.remesh_rounds):
        if len(x) > k.max_vertex_growth * len(lattice.vertices):
            limit = "vertex growth"
            break
        p = x[faces]
        area = 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1).sum()
        excess = int(round((len(faces) - area / (np.sqrt(3.0) / 4.0 * h * h)) / 2.0))  # ~2 faces per op
        if abs(excess) <= 0.005 * len(faces):  # on count: only out-of-band edges left to fix
            excess = 0
        e = _edges(faces, len(x))
        srt = np.sort(np.linalg.norm(x[e[:, 1]] - x[e[:, 0]], axis=1))
        c_thr = max(lo, min(h, srt[min(excess, len(srt) - 1)])) if excess > 0 else lo
        s_thr = min(hi, max(h, srt[max(len(srt) + excess, 0)])) if excess < 0 else hi
        x, faces, rim, n_coll = _collapse_short(x, faces, rim, c_thr, hi, con, con.project(x)[1])
        x, faces, rim, n_split = _split_long(x, faces, rim, s_thr, con)
        if n_coll == 0 and n_split == 0:
            break
        faces = _flip_delaunay(x, faces, con.project(x)[1])
        x, faces, _ = relax(x, faces, k.remesh_steps, stop=False)
        checkpoint(x, faces, f"round {round_ + 1}")
    x, faces, converged = relax(x, faces, k.max_steps)
    faces = _flip_delaunay(x, faces, con.project(x)[1])
    checkpoint(x, faces, "final")
    return result(converged)
