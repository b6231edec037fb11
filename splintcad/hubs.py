"""Node hubs: the B-rep built node by node, then sewn (the first route of :func:`splintcad.solid.build_solid`).

Every bar is cut once, where its cross-section disk is clear of everything
else (its midpoint when that is clear, :func:`plan_cuts`). A node's *hub* is
its sphere united with its bars' pieces on its side of the cuts; neighbouring
hubs then meet only on the cut disks, so the solid is the hubs' faces minus
those disks, sewn along the cut circles: no boolean between hubs at all.

Tilted cuts. On a short bar no perpendicular disk may be clear of both ends,
yet the two ends' envelopes (where their spheres and other bars leave the bar)
often rise on different sides of it, and a tilted plane fits between them
(:func:`plan_tilted_cuts`). The cut is then an ellipse, and the bar's two nodes
stay one-node hubs instead of being fused together. On the paper's draft this
cuts 74 of the 178 bars without a clear disk and takes the nodes in clusters
from 131 to 81 (largest cluster 30 -> 16); on the faithful-optimised lattice
26 of 57, 48 -> 27 (17 -> 10); ``bench/cluster_plan.py`` prints these.

A hub of one node whose bars share one radius is built face by face from
closed-form curves (:mod:`splintcad.hub_faces`, about 10 ms); a hub of mixed
radii, or one hub_faces refuses, is fused by OCCT (about 150 ms). Both run in
worker processes.

Why the fuse is fast. OCCT recognises a cylinder-sphere intersection as a circle only
when the cylinder's axis *location* is exactly the sphere's centre (the test in
``IntAna_QuadQuadGeo`` compares with 0.0); otherwise it walks and approximates
a general quartic curve. A bar piece's cylinder is located at its own node, so
every bar-sphere intersection in a hub is an exact circle, and every pair of
bars at the node (same location, equal radii) an exact pair of ellipses.
Measured on the paper's draft lattice: a sphere-bar fuse 35 ms -> 3-14 ms, a
whole hub 280 ms -> 150-190 ms, the lattice 50 s -> 36 s before direct hubs
(bench/bench_solid.py).

Clusters. Pieces of different nodes must touch nowhere but at their shared
cut disk. Where a lattice is too tight for that (a bar with no clear place to
cut, a node close to another node's bar), the nodes involved are merged into
one *cluster* (:func:`plan_clusters`): its bars between its own nodes stay
whole and it is built as one piece. The contact test is conservative
(exact distances between capsules around the bars, plus a clearance).

A cluster is built from direct hubs, not from primitives. Each bar between
two of its nodes is carried whole by the hub of one end (:func:`_owners`),
from that end's envelope to its trim inside the other end's sphere, so every
node's hub is still a one-node hub and is built face by face. The whole bar's
cylinder is *located at its far node*, so its curves with that node's sphere
and bars are again exact circles and ellipses. OCCT then only splits the
hubs' faces where they cross, and the split faces outside every other hub are
kept (:mod:`splintcad.cluster_union`; a bar neither end can carry joins as a
cylinder of its own). On the paper's draft (17 clusters, 81 nodes) that takes
3.9 s on one core, checks included, where fusing the hubs closed into solids
took 5.0 s and fusing the primitives 19 s. Should that fail, the hubs
closed with their cut disks are fused (a hub that hub_faces refuses joining as
its primitives), then the primitives, batched and one at a time.

Every cluster is checked. Split faces: no cut edge split, every edge used
twice once the cut disks close them, one piece per mesh-union piece and the
volume within 0.2 % of the mesh union of the same primitives. A fused cluster:
one solid per mesh-union piece, the same volume check, and exactly one planar
face, a whole circle or ellipse, per cut bar. A cluster that fails is built the
next way. Directly built one-node hubs are covered by the final checks of the
whole solid. A failure raises :class:`~splintcad.errors.StageError`, and
build_solid falls back to fusing every hub, then to its bisection tree.

The two pieces of a cut bar share one frame (axis, seam direction), so their
cut circles (or ellipses) are the same curve with the same parameters, which
the sewing merges exactly (1e-6 mm).
"""

from __future__ import annotations

import numpy as np
from OCP.BRep import BRep_Builder
from OCP.BRepAdaptor import BRepAdaptor_Curve, BRepAdaptor_Surface
from OCP.BRepAlgoAPI import BRepAlgoAPI_Common
from OCP.BRepBuilderAPI import (BRepBuilderAPI_MakeFace, BRepBuilderAPI_MakeSolid, BRepBuilderAPI_MakeWire,
                                BRepBuilderAPI_Sewing)
from OCP.BRepGProp import BRepGProp_Domain, BRepGProp_Face, BRepGProp_Vinert
from OCP.BRepLib import BRepLib
from OCP.BRepPrim import BRepPrim_Cylinder
from OCP.BRepPrimAPI import BRepPrimAPI_MakeHalfSpace, BRepPrimAPI_MakeSphere
from OCP.GeomAbs import GeomAbs_Circle, GeomAbs_Ellipse, GeomAbs_Plane
from OCP.gp import gp_Ax2, gp_Dir, gp_Pln, gp_Pnt
from OCP.TopAbs import TopAbs_EDGE, TopAbs_FACE, TopAbs_SHELL, TopAbs_WIRE
from OCP.TopoDS import TopoDS_Shape, TopoDS_Shell
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from . import solid as _solid
from .cluster_union import HubRegion, union_faces
from .errors import StageError
from .hub_faces import NotDirect, _bumps, _envelope_value, hub_faces

CLEARANCE_MM = 0.05
"""Halves of different clusters must stay this far apart (beyond their radii)."""

SEW_TOLERANCE_MM = 1e-6
"""Sewing tolerance: the shared cut circles are the same curve, so tiny."""


def _frames(bars: _solid.BarSet) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(unit directions p->q, seam directions, lengths) of every bar."""
    e = bars.edges
    d = bars.nodes[e[:, 1]] - bars.nodes[e[:, 0]]
    length = np.linalg.norm(d, axis=1)
    d /= length[:, None]
    ref = np.where(np.abs(d[:, [0]]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    seam = np.cross(d, ref)
    return d, seam / np.linalg.norm(seam, axis=1)[:, None], length


def envelope_reach(bars: _solid.BarSet, clearance_mm: float = CLEARANCE_MM) -> np.ndarray:
    """(k, 2) how far (mm, from the node centre) the node's sphere and its other bars reach along each
    bar from its first and its second node, plus ``clearance_mm``: the bar's cross-section disk
    is clear of them beyond that.

    The disk (radius r_k) must be clear of the node sphere (distance > R) and
    of every other bar at the node. A bar of radius r_l at angle theta to bar
    k, from the same node, meets the plane of k's disk at t tan(theta) from its
    centre; the two are clear when t > (r_l + r_k cos(theta)) / sin(theta)
    (theta < 90 deg), or t > r_l (theta >= 90 deg), and beyond that point the
    two cylinders do not meet at all.
    """
    e, n = bars.edges, len(bars.nodes)
    d, _, length = _frames(bars)
    rb = bars.bar_radius
    # Every (bar k, other bar l) pair at a shared node, as directions out of that node.
    ends = np.concatenate([np.stack([np.arange(len(e)), np.zeros(len(e), int)], 1),
                           np.stack([np.arange(len(e)), np.ones(len(e), int)], 1)])
    node = e[ends[:, 0], ends[:, 1]]
    out = np.where(ends[:, 1:] == 0, d[ends[:, 0]], -d[ends[:, 0]])
    order = np.argsort(node, kind="stable")
    cnt = np.bincount(node, minlength=n)
    group_start = np.cumsum(cnt) - cnt  # where each node's bar-ends start in `order`
    xs = np.repeat(np.arange(len(node)), cnt[node])
    offs = np.arange(len(xs)) - np.repeat(np.cumsum(cnt[node]) - cnt[node], cnt[node])
    ys = order[group_start[node[xs]] + offs]
    keep = xs != ys
    xs, ys = xs[keep], ys[keep]
    cos = np.clip(np.einsum("ij,ij->i", out[xs], out[ys]), -1.0, 1.0)
    sin = np.sqrt(1.0 - cos ** 2)
    rk, rl = rb[ends[xs, 0]], rb[ends[ys, 0]]
    with np.errstate(divide="ignore"):
        need = np.where(cos > 0, (rl + rk * cos) / np.maximum(sin, 1e-12), rl)
    # Clear distance from each bar-end's node: the sphere and every other bar there.
    clear = bars.node_radius[node] + clearance_mm
    np.maximum.at(clear, xs, need + clearance_mm)
    return np.stack([clear[: len(e)], clear[len(e):]], axis=1)


def plan_cuts(bars: _solid.BarSet, clearance_mm: float = CLEARANCE_MM) -> np.ndarray:
    """(k,) where to cut every bar, mm from its first node; NaN where no place is clear.

    The cut disk must lie beyond both nodes' :func:`envelope_reach`. The
    midpoint is used when it is clear, else the middle of the clear stretch.
    """
    reach = envelope_reach(bars, clearance_mm)
    length = _frames(bars)[2]
    lo, hi = reach[:, 0], length - reach[:, 1]
    mid = 0.5 * length
    cut = np.where((lo <= mid) & (mid <= hi), mid, 0.5 * (lo + hi))
    return np.where(lo < hi, cut, np.nan)


MAX_TILT = 1.0
"""Steepest tilted cut (tangent of its angle from perpendicular to the bar): 45 degrees."""

_TILT_ANGLES = np.linspace(0.0, 2.0 * np.pi, 180, endpoint=False)


def bar_envelope(bars: _solid.BarSet, k: int, node: int, u: np.ndarray, frames=None) -> np.ndarray:
    """How far (mm from ``node`` along bar k) its sphere and other bars reach on bar k's cylinder at
    angles u (from the bar's seam), as :mod:`splintcad.hub_faces` builds it; raises NotDirect where
    hub_faces cannot build the node (bars of different radii, parallel bars). ``frames``: the
    bars' (directions, seams), if already at hand."""
    d, seam = _frames(bars)[:2] if frames is None else frames
    ks = np.nonzero((bars.edges == node).any(axis=1))[0]
    if np.ptp(bars.bar_radius[ks]) > 0:
        raise NotDirect("the node's bars differ in radius")
    sign = np.where(bars.edges[ks, 0] == node, 1.0, -1.0)
    r, big_r = float(bars.bar_radius[k]), float(bars.node_radius[node])
    c, uj = _bumps(sign[:, None] * d[ks], seam[ks], np.cross(d[ks], seam[ks]), r)
    row = int(np.nonzero(ks == k)[0][0])
    return _envelope_value(u, np.sqrt(max(big_r ** 2 - r ** 2, 0.0)), c[row], uj[row]).max(axis=1)


def _best_tilt(lo: np.ndarray, hi: np.ndarray, bound: float, r: float, length: float, near: float,
               far: float) -> tuple[float, float, float, float]:
    """The plane w(u) = v + s cos u + t sin u (|s|, |t| <= bound) between lo(u) and hi(u) with the
    largest least gap m, by a grid over (s, t) refined twice: (v, s, t, m).

    Its disk must also stay clear of the node spheres, which reach past the
    envelopes inside the bar: a plane through the axis at v, tilted by alpha
    (tan alpha = |(s, t)| / r), is v cos(alpha) from the first node and
    (length - v) cos(alpha) from the second, which must be at least ``near``
    and ``far``."""
    cos, sin = np.cos(_TILT_ANGLES), np.sin(_TILT_ANGLES)
    centre, step = np.zeros(2), bound
    for _ in range(3):
        g = np.linspace(-1.0, 1.0, 15) * step
        st = (centre + np.stack(np.meshgrid(g, g), -1).reshape(-1, 2)).clip(-bound, bound)
        w = st[:, :1] * cos + st[:, 1:] * sin  # (grid, angles)
        secant = np.sqrt(1.0 + (st ** 2).sum(axis=1) / r ** 2)  # 1 / cos(alpha)
        floor = np.maximum((lo - w).max(axis=1), near * secant)
        ceiling = np.minimum((hi - w).min(axis=1), length - far * secant)
        best = int(np.argmax(ceiling - floor))
        centre, step = st[best], step / 7.0
    return 0.5 * (floor[best] + ceiling[best]), st[best, 0], st[best, 1], 0.5 * (ceiling[best] - floor[best])


def plan_tilted_cuts(bars: _solid.BarSet, cut: np.ndarray,
                     clearance_mm: float = CLEARANCE_MM) -> tuple[np.ndarray, np.ndarray]:
    """Tilted planes for the bars :func:`plan_cuts` could not cut (NaN): ``cut`` with those filled in,
    and (k, 2) tilts (s, t), zero for a perpendicular cut.

    Bar k's cut then meets its cylinder at w(u) = cut + s cos u + t sin u (mm
    from its first node, at angle u from its seam), an ellipse. Often a short
    bar's two envelopes rise on different sides, so a tilted plane clears both
    where no perpendicular one does, and the two nodes need not be fused
    together. The plane keeps the largest least gap to both envelopes (plus
    ``clearance_mm``) at 180 angles (:func:`_best_tilt`); between them a bump
    of height c rises by at most c (pi/180)^2 / 2, 0.0015 mm for c = 10 mm.
    Its tilt is at most ``MAX_TILT`` (|s|, |t| <= r MAX_TILT / sqrt 2).
    """
    cut, tilt = cut.copy(), np.zeros((len(cut), 2))
    d, seam, length = _frames(bars)
    for k in np.nonzero(np.isnan(cut))[0].tolist():
        i, j = bars.edges[k]
        try:
            lo = bar_envelope(bars, k, i, _TILT_ANGLES, (d, seam)) + clearance_mm
            hi = length[k] - bar_envelope(bars, k, j, _TILT_ANGLES, (d, seam)) - clearance_mm
        except NotDirect:
            continue
        r = float(bars.bar_radius[k])
        near, far = (float(bars.node_radius[end]) + clearance_mm for end in (i, j))
        v, s, t, margin = _best_tilt(lo, hi, r * MAX_TILT / np.sqrt(2.0), r, float(length[k]), near, far)
        if margin > 0:
            cut[k], tilt[k] = v, (s, t)
    return cut, tilt


def _segment_distance(p1: np.ndarray, q1: np.ndarray, p2: np.ndarray, q2: np.ndarray) -> np.ndarray:
    """(m,) smallest distances between segments p1-q1 and p2-q2 (rows; a segment may be a point),
    after Ericson, Real-Time Collision Detection, 5.1.9."""
    d1, d2, r = q1 - p1, q2 - p2, p1 - p2
    a, e = np.einsum("ij,ij->i", d1, d1), np.einsum("ij,ij->i", d2, d2)
    b, c, f = np.einsum("ij,ij->i", d1, d2), np.einsum("ij,ij->i", d1, r), np.einsum("ij,ij->i", d2, r)
    tiny = 1e-12
    safe_a, safe_e = np.where(a > tiny, a, 1.0), np.where(e > tiny, e, 1.0)
    den = a * e - b * b
    # General case: s from the lines' closest points (0 for parallel lines), t from s, both clamped.
    s = np.clip((b * f - c * e) / np.where(den > 0, den, 1.0), 0, 1)
    s = np.where(den > tiny * np.maximum(a * e, tiny), s, 0.0)
    t = (b * s + f) / safe_e
    s = np.where(t < 0, np.clip(-c / safe_a, 0, 1), np.where(t > 1, np.clip((b - c) / safe_a, 0, 1), s))
    t = np.clip(t, 0, 1)
    # A point against a segment, and a point against a point.
    s = np.where(e <= tiny, np.clip(-c / safe_a, 0, 1), s)
    t = np.where(e <= tiny, 0.0, t)
    s = np.where(a <= tiny, 0.0, s)
    t = np.where(a <= tiny, np.clip(f / safe_e, 0, 1), t)
    s = np.where((a <= tiny) & (e <= tiny), 0.0, s)
    t = np.where((a <= tiny) & (e <= tiny), 0.0, t)
    return np.linalg.norm(p1 + s[:, None] * d1 - (p2 + t[:, None] * d2), axis=1)


def plan_clusters(bars: _solid.BarSet, cut: np.ndarray, clearance_mm: float = CLEARANCE_MM,
                  tilt: np.ndarray | None = None) -> np.ndarray:
    """(n,) cluster label of every node: nodes whose pieces may touch share a label.

    A bar without a clear cut joins its two nodes. Then two primitives owned by
    different nodes (the pieces, a bar's part on either side of its cut owned
    by that side's node, and the spheres) join their owners when the capsules
    around them come within ``clearance_mm``: exact segment distances (capsules
    contain the cylinders, so no contact is missed), for the pairs whose axes,
    sampled every ``s`` mm, come within the largest such distance plus ``s``.
    Pairs of bars sharing a node, and a sphere with its own bars, are exempt:
    :func:`plan_cuts` keeps those apart exactly. A piece cut by a tilted plane
    (``tilt``, :func:`plan_tilted_cuts`) is taken to reach as far as its cut
    ellipse does. (Sampled distances with a margin of ``s``, as before, fused
    6 more nodes of the faithful wrist lattice, 3 of the paper's draft.)
    """
    e, n = bars.edges, len(bars.nodes)
    t0, t1 = _solid.bar_trims(bars)
    d, _, length = _frames(bars)
    p, q = bars.nodes[e[:, 0]], bars.nodes[e[:, 1]]
    whole = np.isnan(cut)
    c = np.where(whole, 0.5 * length, cut)
    s = 0.25 * float(bars.bar_radius.min())
    # Piece h of bar k: h = 2k (at node e[k,0]) from p + t0 d to the cut, h = 2k + 1 from the cut to q - t1 d.
    rho = np.zeros(len(e)) if tilt is None else np.hypot(tilt[:, 0], tilt[:, 1])
    a = np.stack([p + t0[:, None] * d, p + (c - rho)[:, None] * d], axis=1).reshape(-1, 3)
    b = np.stack([p + (c + rho)[:, None] * d, q - t1[:, None] * d], axis=1).reshape(-1, 3)
    counts = np.maximum(2, np.ceil(np.linalg.norm(b - a, axis=1) / s).astype(int) + 1)
    piece = np.repeat(np.arange(len(a)), counts)
    first = np.repeat(np.cumsum(counts) - counts, counts)
    frac = (np.arange(counts.sum()) - first) / np.repeat(counts - 1, counts)
    pts = np.vstack([a[piece] + frac[:, None] * (b - a)[piece], bars.nodes])
    # Per primitive (piece h, or sphere 2k + v): its segment, radius, owner and bar (-1: a sphere).
    seg_a, seg_b = np.vstack([a, bars.nodes]), np.vstack([b, bars.nodes])
    rad = np.concatenate([np.repeat(bars.bar_radius, 2), bars.node_radius])
    own = np.concatenate([e.ravel(), np.arange(n)])
    bar_of = np.concatenate([np.arange(2 * len(e)) // 2, np.full(n, -1)])
    prim = np.concatenate([piece, 2 * len(e) + np.arange(n)])  # the primitive of every sample
    pairs = cKDTree(pts).query_pairs(2 * float(rad.max()) + clearance_mm + s, output_type="ndarray")
    pair = prim[pairs]
    pair = np.unique(np.sort(pair[own[pair[:, 0]] != own[pair[:, 1]]], axis=1), axis=0)  # candidates, each once
    i, j = pair[:, 0], pair[:, 1]
    ends_i = np.where(bar_of[i, None] >= 0, e[np.maximum(bar_of[i], 0)], own[i, None])  # a sphere: its node
    ends_j = np.where(bar_of[j, None] >= 0, e[np.maximum(bar_of[j], 0)], own[j, None])
    share = (ends_i[:, :, None] == ends_j[:, None, :]).any(axis=(1, 2))
    i, j = i[~share], j[~share]
    touch = _segment_distance(seg_a[i], seg_b[i], seg_a[j], seg_b[j]) < rad[i] + rad[j] + clearance_mm
    links = np.vstack([np.stack([own[i[touch]], own[j[touch]]], 1), e[whole]])
    g = coo_matrix((np.ones(len(links)), (links[:, 0], links[:, 1])), shape=(n, n))
    return connected_components(g, directed=False)[1]


# --------------------------------------------------------------------------
# one cluster (runs in a worker process; the bars are solid._BARS)
# --------------------------------------------------------------------------
_CACHE: dict = {}


def _geometry(bars: _solid.BarSet) -> dict:
    """Per-bar frames, trims and envelope reach, and per-node sphere frames, computed once per process."""
    if _CACHE.get("bars") is not bars:
        d, seam, length = _frames(bars)
        t0, t1 = _solid.bar_trims(bars)
        _CACHE.update(bars=bars, d=d, seam=seam, length=length, t0=t0, t1=t1, reach=envelope_reach(bars),
                      sphere=_solid._sphere_frames(bars))
    return _CACHE


def _cylinder(centre: np.ndarray, direction: np.ndarray, seam: np.ndarray, radius: float,
              v0: float, v1: float) -> TopoDS_Shape:
    """Solid cylinder whose axis is *located at* ``centre`` (see the module docstring), axial extent v0..v1 mm."""
    prim = BRepPrim_Cylinder(gp_Ax2(gp_Pnt(*centre.tolist()), gp_Dir(*direction.tolist()), gp_Dir(*seam.tolist())),
                             float(radius), float(v1))
    prim.VMin(float(v0))
    prim.VMax(float(v1))
    return BRepBuilderAPI_MakeSolid(prim.Shell()).Solid()


def _cut_normals(d: np.ndarray, seam: np.ndarray, r: float, tilt: np.ndarray) -> np.ndarray:
    """Unit normals (towards the bar's second node) of cut planes tilted by (s, t) on bars along d
    with seams ``seam`` (rows, or one bar): the plane meets the cylinder at w(u) = v + s cos u + t sin u."""
    normal = r * d - tilt[..., :1] * seam - tilt[..., 1:] * np.cross(d, seam)
    return normal / np.linalg.norm(normal, axis=-1, keepdims=True)


def _piece(bars: _solid.BarSet, k: int, node: int, cut: np.ndarray, whole: bool, solid: bool = True,
           tilt: np.ndarray | None = None):
    """Bar k, whole or its piece at ``node`` (up to its cut, tilted by ``tilt[k]`` if given): as an
    OCCT solid (None unless ``solid``), as a segment (start, end) for the mesh check, and the
    tilted cut's plane as manifold3d's ``trim_by_plane`` takes it (unit normal into the piece,
    offset; None for a perpendicular cut). A tilted piece's segment runs on to the farthest
    point of its cut; the plane trims it."""
    g = _geometry(bars)
    i, j = bars.edges[k]
    d, seam, length, t0, t1 = g["d"][k], g["seam"][k], g["length"][k], g["t0"][k], g["t1"][k]
    s, t = (0.0, 0.0) if whole or tilt is None else tilt[k]
    rho = float(np.hypot(s, t))
    if whole or node == i:  # located at its first node
        c, v0, v1 = bars.nodes[i], t0, length - t1 if whole else cut[k]
        ext = (0.0, rho)
    else:  # the piece at j: same axis direction and seam as the piece at i
        c, v0, v1 = bars.nodes[j], cut[k] - length, -t1
        ext = (rho, 0.0)
    shape, trim = None, None
    if rho > 0:
        at = bars.nodes[i] + cut[k] * d  # where the plane crosses the axis
        normal = _cut_normals(d, seam, float(bars.bar_radius[k]), np.array([s, t]))
        into = -normal if node == i else normal
        trim = (into, float(into @ at))
    if solid:
        shape = _cylinder(c, d, seam, bars.bar_radius[k], v0 - ext[0], v1 + ext[1])
        if trim is not None:  # cut by the tilted plane, keeping the node's side
            plane = BRepBuilderAPI_MakeFace(gp_Pln(gp_Pnt(*at.tolist()), gp_Dir(*normal.tolist()))).Face()
            half = BRepPrimAPI_MakeHalfSpace(plane, gp_Pnt(*bars.nodes[node].tolist())).Solid()
            op = BRepAlgoAPI_Common(shape, half)
            if not op.IsDone() or len(_solid.solids_of(op.Shape())) != 1:
                raise StageError(f"cutting bar {k} by its tilted plane failed")
            shape = _solid.solids_of(op.Shape())[0]
    return shape, (c + (v0 - ext[0]) * d, c + (v1 + ext[1]) * d), trim


def _sphere(bars: _solid.BarSet, node: int) -> TopoDS_Shape:
    f = _geometry(bars)["sphere"][node]
    return BRepPrimAPI_MakeSphere(gp_Ax2(gp_Pnt(*bars.nodes[node].tolist()), gp_Dir(*f[0].tolist()),
                                         gp_Dir(*f[1].tolist())), float(bars.node_radius[node])).Shape()


def _cluster_parts(bars: _solid.BarSet, nodes: np.ndarray, cut: np.ndarray, solids: bool = True,
                   tilt: np.ndarray | None = None):
    """OCCT primitives of a cluster (only if ``solids``), the same primitives as segments and tilted
    cut planes for the mesh check (:func:`splintcad.solid.mesh_of_segments`), and the cut-bar count."""
    e = bars.edges
    inside = np.zeros(len(bars.nodes), bool)
    inside[nodes] = True
    at = np.nonzero(inside[e[:, 0]] | inside[e[:, 1]])[0]
    shapes, seg_a, seg_b, trims = [], [], [], []
    for k in at.tolist():
        i, j = e[k]
        shape, (a, b), trim = _piece(bars, k, i if inside[i] else j, cut, whole=bool(inside[i] and inside[j]),
                                     solid=solids, tilt=tilt)
        shapes.append(shape)
        seg_a.append(a), seg_b.append(b), trims.append(trim)
    shapes += [_sphere(bars, v) for v in nodes.tolist()] if solids else []
    cut = int((inside[e[at, 0]] != inside[e[at, 1]]).sum())
    return shapes, (np.array(seg_a), np.array(seg_b), bars.bar_radius[at], trims), cut


CUT, LOOSE = -1, -2
"""Owner codes of :func:`_owners`: a bar cut into a piece at each end; a bar fused as a cylinder of its own."""


def _owners(bars: _solid.BarSet, nodes: np.ndarray) -> np.ndarray:
    """(k,) which hub carries each bar when a cluster is built from direct hubs: ``CUT`` (a piece in
    each end's hub), the node whose hub carries it whole, or ``LOOSE``.

    A bar with both ends in the cluster is carried whole, to its far end's
    trim inside the far sphere, by the end whose envelope it outreaches
    (the one that reaches less far along it when both can); a bar that
    neither end's envelope lets go before the far node is ``LOOSE``.
    """
    g, e = _geometry(bars), bars.edges
    inside = np.zeros(len(bars.nodes), bool)
    inside[nodes] = True
    inner = inside[e[:, 0]] & inside[e[:, 1]]
    reach, length = g["reach"], g["length"]
    by_first = reach[:, 0] < length - g["t1"]
    by_second = reach[:, 1] < length - g["t0"]
    first = by_first & (~by_second | (reach[:, 0] <= reach[:, 1]))
    owner = np.full(len(e), CUT)
    owner[inner] = LOOSE
    owner[inner & by_second] = e[inner & by_second, 1]
    owner[inner & first] = e[inner & first, 0]
    return owner


def _hub_bars(bars: _solid.BarSet, node: int, cut: np.ndarray, owner: np.ndarray,
              tilt: np.ndarray | None = None):
    """The bars of ``node``'s hub (its cut bars and the whole bars it carries): indices, sign (+1 where
    the bar points away from the node), where each ends along its axis from the node (mm), where
    its cylinder surface is located (the far node for a whole bar), and its cut's tilt (s, t)."""
    g, e = _geometry(bars), bars.edges
    ks = np.nonzero((e == node).any(axis=1))[0]
    ks = ks[(owner[ks] == CUT) | (owner[ks] == node)]
    sign = np.where(e[ks, 0] == node, 1.0, -1.0)
    length = g["length"][ks]
    whole = owner[ks] == node
    v_cut = np.where(whole, sign * (length - np.where(sign > 0, g["t1"][ks], g["t0"][ks])),
                     np.where(sign > 0, cut[ks], cut[ks] - length))
    far = np.where(sign > 0, e[ks, 1], e[ks, 0])
    origin = np.where(whole[:, None], bars.nodes[far], bars.nodes[node])
    tilts = np.zeros((len(ks), 2)) if tilt is None else np.where(whole[:, None], 0.0, tilt[ks])
    return ks, sign, v_cut, origin, tilts


def _hub_primitives(bars: _solid.BarSet, node: int, cut: np.ndarray, owner: np.ndarray,
                    tilt: np.ndarray | None = None) -> list:
    """The hub of ``node`` as OCCT primitives (its sphere and bar cylinders), for a fuse."""
    ks = _hub_bars(bars, node, cut, owner)[0]
    return [_sphere(bars, node)] + [_piece(bars, k, node, cut, whole=owner[k] == node, tilt=tilt)[0]
                                    for k in ks.tolist()]


def _cluster_solids(bars: _solid.BarSet, nodes: np.ndarray, cut: np.ndarray,
                    tilt: np.ndarray | None = None) -> tuple[list, int]:
    """Solids whose union is the cluster, for one fuse: every node's hub built directly and closed
    with its cut disks (or as primitives where that is refused), and the loose bars' cylinders.
    Returns them and the number of directly built hubs."""
    owner = _owners(bars, nodes)
    shapes, direct = [], 0
    for v in nodes.tolist():
        try:
            shapes.append(_hub_solid(*_direct_hub(bars, v, cut, owner, tilt)))
            direct += 1
        except NotDirect:
            shapes += _hub_primitives(bars, v, cut, owner, tilt)
    shapes += [_piece(bars, k, -1, cut, whole=True)[0] for k in np.nonzero(owner == LOOSE)[0].tolist()]
    return shapes, direct


def _cluster_union(bars: _solid.BarSet, nodes: np.ndarray, cut: np.ndarray,
                   tilt: np.ndarray | None = None) -> tuple[list, list, int]:
    """The cluster's union as faces, every hub built directly and left open at its cuts
    (:func:`splintcad.cluster_union.union_faces`): the kept faces, the disks closing the bars that
    leave the cluster, and the pieces they make. A bar neither end can carry joins as a cylinder
    of its own, a node whose bars its neighbours all carry as a bare sphere. Raises NotDirect where
    a hub cannot be built directly."""
    g = _geometry(bars)
    owner = _owners(bars, nodes)
    hubs, cut_edges = [], []
    for k in np.nonzero(owner == LOOSE)[0].tolist():  # a cylinder of its own, from trim to trim
        shape, (start, end), _ = _piece(bars, k, -1, cut, whole=True)
        d = g["d"][k]
        region = HubRegion(start, 0.0, d[None], float(bars.bar_radius[k]), d[None], np.array([d @ end]))
        hubs.append((_solid.subshapes(shape, TopAbs_FACE), region))
    for v in nodes.tolist():
        ks, _, v_cut, _, tilts = _hub_bars(bars, v, cut, owner, tilt)
        c = bars.nodes[v]
        if not len(ks):  # all its bars carried by its neighbours: a bare sphere
            none = np.zeros((0, 3))
            region = HubRegion(c, float(bars.node_radius[v]), none, 0.0, none, np.zeros(0))
            hubs.append((_solid.subshapes(_sphere(bars, v), TopAbs_FACE), region))
            continue
        faces, cuts, sign = _direct_hub(bars, v, cut, owner, tilt)
        d, r = g["d"][ks], float(bars.bar_radius[ks[0]])
        # Each piece ends at its cut plane, or a whole bar (no tilt) at its far trim.
        normal = sign[:, None] * _cut_normals(d, g["seam"][ks], r, tilts)
        offset = np.einsum("ij,ij->i", normal, c + v_cut[:, None] * d)
        hubs.append((faces, HubRegion(c, float(bars.node_radius[v]), sign[:, None] * d, r, normal, offset)))
        cut_edges += [(e, bool(s > 0)) for e, s, k in zip(cuts, sign, ks.tolist()) if owner[k] == CUT]
    return union_faces(hubs, cut_edges)


def _hub_solid(faces: list, cuts: list, sign: np.ndarray) -> TopoDS_Shape:
    """A directly built hub closed with planar disks on its cut edges (shared edges, no sewing)."""
    builder, shell = BRep_Builder(), TopoDS_Shell()
    builder.MakeShell(shell)
    for f in faces:
        builder.Add(shell, f)
    for e, s in zip(cuts, sign):
        disk = BRepBuilderAPI_MakeFace(BRepBuilderAPI_MakeWire(e).Wire(), True).Face()
        builder.Add(shell, disk if s > 0 else disk.Reversed())  # outward: along the bar, away from the node
    shell.Closed(True)
    return BRepBuilderAPI_MakeSolid(shell).Solid()


def _is_disk(face) -> bool:
    """A planar face bounded by one wire of arcs of one circle or ellipse (a cut disk left whole,
    perpendicular or tilted; a fuse may split a tilted one's ellipse in two)."""
    if BRepAdaptor_Surface(face).GetType() != GeomAbs_Plane or len(_solid.subshapes(face, TopAbs_WIRE)) != 1:
        return False
    conics = []
    for e in _solid.subshapes(face, TopAbs_EDGE):
        curve = BRepAdaptor_Curve(e)
        if curve.GetType() == GeomAbs_Circle:
            c, radii = curve.Circle().Location(), (curve.Circle().Radius(),) * 2
        elif curve.GetType() == GeomAbs_Ellipse:
            c, radii = curve.Ellipse().Location(), (curve.Ellipse().MajorRadius(), curve.Ellipse().MinorRadius())
        else:
            return False
        conics.append((c.X(), c.Y(), c.Z()) + radii)
    return bool(conics) and bool(np.ptp(np.array(conics), axis=0).max() < 1e-7)


def run_cluster(job: tuple) -> tuple[bytes, float, float, int, float, str]:
    """Worker: build one cluster (its nodes, every bar's cut, whether to build it from direct hubs, and
    every bar's cut tilt or None) and check it; return (BRep text of its faces, volume mm^3,
    mesh-union volume mm^3, directly built hubs in it, the volume mm^3 its faces other than the
    cut disks add to the sewn solid (see :func:`face_volume`), the way it was built: ``"faces"``
    (:func:`_cluster_union`), ``"from_hubs"``, ``"batched"`` or ``"one_by_one"``)."""
    bars = _solid._BARS
    assert bars is not None
    nodes, cuts, direct, tilt = job
    (a, b, r, trims), cut = _cluster_parts(bars, nodes, cuts, solids=False, tilt=tilt)[1:]
    mesh = _solid.mesh_of_segments(a, b, r, bars.nodes[nodes], bars.node_radius[nodes], _solid.CHECK_SEGMENTS, trims)
    mv, pieces = mesh.volume(), len(mesh.decompose())

    def problem(shape: TopoDS_Shape) -> tuple[str | None, float, list]:
        """What is wrong with a fused cluster (None: nothing), its volume (mm^3, to 1e-3) and its planar faces."""
        vol, solids = _solid.volume_and_centre(shape, rel_error=1e-3)[0], len(_solid.solids_of(shape))
        if solids != pieces or abs(vol - mv) > _solid.VOLUME_TOLERANCE * mv:
            return f"{solids} solids ({pieces} expected), volume {vol:.1f} mm3 vs mesh union {mv:.1f} mm3", vol, []
        planar = [f for f in _solid.subshapes(shape, TopAbs_FACE) if BRepAdaptor_Surface(f).GetType() == GeomAbs_Plane]
        if len(planar) != cut or not all(_is_disk(f) for f in planar):
            return (f"{len(planar)} planar faces for {cut} cut bars "
                    "(a cut disk is not whole: the cluster plan missed a contact)"), vol, planar
        return None, vol, planar

    def from_hubs() -> tuple[TopoDS_Shape, int]:
        solids, n = _cluster_solids(bars, nodes, cuts, tilt)
        if not n:
            raise NotDirect("no hub of the cluster can be built directly")
        return _solid._fuse(solids), n

    def batched() -> tuple[TopoDS_Shape, int]:
        return _solid._fuse(_cluster_parts(bars, nodes, cuts, tilt=tilt)[0]), 0

    def one_by_one() -> tuple[TopoDS_Shape, int]:
        shapes = _cluster_parts(bars, nodes, cuts, tilt=tilt)[0]
        shape = shapes[0]
        for nxt in shapes[1:]:
            shape = _solid._fuse([shape, nxt])
        return shape, 0

    def from_faces() -> tuple[bytes, float, float, int, float, str]:
        kept, disks, found = _cluster_union(bars, nodes, cuts, tilt)
        contribution = face_volume(kept)
        vol = contribution + face_volume(disks)
        if found != pieces or abs(vol - mv) > _solid.VOLUME_TOLERANCE * mv:
            raise StageError(f"{found} pieces ({pieces} expected), volume {vol:.1f} mm3 vs mesh union "
                             f"{mv:.1f} mm3")
        return _solid._to_brep(_solid.compound(kept)), vol, mv, len(nodes), contribution, "faces"

    problems = []
    if direct:  # the hubs' faces split where they cross, no solids: a fifth faster than fusing them closed
        try:
            return from_faces()
        except (NotDirect, StageError) as exc:
            problems.append(f"hub faces: {exc}")
    # Then the direct hubs fused (3.7x faster than the primitives on the draft); else one batched fuse of the
    # primitives; else, for a multi-node cluster (the faithful wrist lattice once gave 37 solids for
    # 45 primitives batched), one primitive at a time. A single hub has no third way.
    ways = ([from_hubs] if direct else []) + [batched] + ([one_by_one] if len(nodes) > 1 else [])
    for way in ways:
        try:
            shape, n = way()
        except (NotDirect, StageError) as exc:
            problems.append(str(exc))
            continue
        why, vol, disks = problem(shape)
        if why is None:
            return _solid._to_brep(shape), vol, mv, n, vol - face_volume(disks), way.__name__
        problems.append(why)
    raise StageError(f"hub of nodes {nodes.tolist()}: " + "; ".join(problems))


# --------------------------------------------------------------------------
# all clusters, sewn
# --------------------------------------------------------------------------
def face_volume(faces) -> float:
    """What ``faces`` (a list, or a shape: its faces) add to the volume of a solid they bound (mm^3):
    each face's cone to the origin, integrated as OCCT does for a solid (adaptive, to 1e-3).

    About one fixed point these add up: the sewn solid's volume is the sum over
    the hubs and clusters sewn into it, computed by the workers that built
    them. (BRepGProp's own functions integrate about a point of their choosing,
    which is only the same for a closed shape.)
    """
    if isinstance(faces, TopoDS_Shape):
        faces = _solid.subshapes(faces, TopAbs_FACE)
    origin = gp_Pnt(0.0, 0.0, 0.0)
    return float(sum(BRepGProp_Vinert(BRepGProp_Face(f, True), BRepGProp_Domain(f), origin, 1e-3).Mass()
                     for f in faces))


def sew_clusters(shapes: list[TopoDS_Shape], faces: list = ()) -> TopoDS_Shape:
    """Sew the fused clusters' faces, cut disks left out, and the directly built hubs' ``faces``
    into closed shells, one solid each, and return a compound of the solids.

    Raises :class:`StageError` when an edge stays free or is shared by more
    than two faces, or a shell does not bound a solid.
    """
    sew = BRepBuilderAPI_Sewing(SEW_TOLERANCE_MM)
    for shape in shapes:
        for f in _solid.subshapes(shape, TopAbs_FACE):
            if BRepAdaptor_Surface(f).GetType() != GeomAbs_Plane:
                sew.Add(f)
    for f in faces:
        sew.Add(f)
    sew.Perform()
    if sew.NbFreeEdges() or sew.NbMultipleEdges():
        raise StageError(f"sewing the hubs left {sew.NbFreeEdges()} free and {sew.NbMultipleEdges()} "
                         "multiple edges")
    solids = []
    for shell in _solid.subshapes(sew.SewedShape(), TopAbs_SHELL):
        sol = BRepBuilderAPI_MakeSolid(shell).Solid()
        # Sewing may turn a shell the other way round: orient it so the solid is its inside.
        if not BRepLib.OrientClosedSolid_s(sol):
            raise StageError("a sewn shell does not bound a solid")
        solids.append(sol)
    return _solid.compound(solids)  # a compound even for one solid, like a fuse result (build123d's Part wants one)


def _direct_hub(bars: _solid.BarSet, node: int, cut: np.ndarray, owner: np.ndarray | None = None,
                tilt: np.ndarray | None = None) -> tuple[list, list, np.ndarray]:
    """The faces, cut edges and bar signs of ``node``'s hub built without a boolean
    (:func:`splintcad.hub_faces.hub_faces`); ``owner`` as :func:`_owners` gives it (default: every bar
    cut), ``tilt`` as :func:`plan_tilted_cuts` gives it (default: none)."""
    g = _geometry(bars)
    owner = np.full(len(bars.edges), CUT) if owner is None else owner
    ks, sign, v_cut, origin, tilts = _hub_bars(bars, node, cut, owner, tilt)
    if not len(ks):
        raise NotDirect("the node's hub has no bars")
    if np.ptp(bars.bar_radius[ks]) > 0:
        raise NotDirect("the node's bars differ in radius")
    faces, cuts = hub_faces(bars.nodes[node], float(bars.node_radius[node]), float(bars.bar_radius[ks[0]]),
                            g["d"][ks], g["seam"][ks], sign, v_cut, origin, tilts)
    return faces, cuts, sign


def run_direct(job: tuple) -> tuple[bytes, list[int], float]:
    """Worker: build one-node hubs directly (their nodes, every bar's cut and its tilt or None);
    return (BRep text of a compound of their faces, the nodes that cannot be built directly and must
    be fused, the volume mm^3 the faces add to the sewn solid, see :func:`face_volume`)."""
    bars = _solid._BARS
    assert bars is not None
    nodes, cut, tilt = job
    faces, refused = [], []
    for node in nodes.tolist():
        try:
            faces += _direct_hub(bars, node, cut, tilt=tilt)[0]
        except NotDirect:
            refused.append(node)
    return _solid._to_brep(_solid.compound(faces)), refused, face_volume(faces)


DIRECT_BATCH = 8
"""One-node hubs per worker job (each takes about 10 ms to build, 1.4 ms to integrate its faces' volume and
0.7 ms to pass as BRep text)."""


def fuse_hubs(bars: _solid.BarSet, workers: int,
              direct: bool = True) -> tuple[TopoDS_Shape, float, tuple[float, int], dict]:
    """The solid of all bars by clusters of node hubs, sewn.

    Returns (shape, its volume mm^3 (summed over its faces, :func:`face_volume`), (mesh-union volume mm^3,
    mesh-union pieces), timings).
    With ``direct``, one-node clusters are built face by face
    (:mod:`splintcad.hub_faces`) and larger ones from such hubs' faces split
    where they cross (:func:`_cluster_union`); what cannot be built so is
    fused (:func:`run_cluster`). All of it runs in ``workers`` processes, in a
    fixed order (deterministic), and one worker computes the mesh union of
    everything for the final check meanwhile.
    """
    import time

    # The pool first: one worker computes the mesh union while this process plans.
    pool = _solid.worker_pool(bars, workers)

    def run(fn, jobs):
        return map(fn, jobs) if pool is None else pool.map(fn, jobs, chunksize=1)

    try:
        mesh_future = None if pool is None else pool.submit(_solid.mesh_union_volume)
        t = time.perf_counter()
        cut, tilt = plan_tilted_cuts(bars, plan_cuts(bars))
        label = plan_clusters(bars, cut, tilt=tilt)
        sizes = np.bincount(label)
        clusters = list(np.split(np.argsort(label, kind="stable"), np.cumsum(sizes)[:-1]))
        single = np.array([len(c) == 1 and direct for c in clusters])
        timing = {"clusters": len(clusters), "cluster_nodes": int(sizes[sizes > 1].sum()),
                  "tilted_cuts": int((tilt != 0).any(axis=1).sum()),
                  "largest_cluster": int(sizes.max()), "plan_s": round(time.perf_counter() - t, 2)}
        t = time.perf_counter()
        # Largest clusters first, so a big one does not finish last alone (a fixed order: deterministic).
        fused = sorted(np.nonzero(~single)[0].tolist(), key=lambda c: -len(clusters[c]))
        fused_done = run(run_cluster, [(clusters[c], cut, direct, tilt) for c in fused])
        nodes = np.array([clusters[c][0] for c in np.nonzero(single)[0]], dtype=int)
        batches = [nodes[i:i + DIRECT_BATCH] for i in range(0, len(nodes), DIRECT_BATCH)]
        direct_done = list(run(run_direct, [(b, cut, tilt) for b in batches]))
        refused = [n for _, r, _ in direct_done for n in r]
        timing["direct_hubs"] = len(nodes) - len(refused)
        parts = list(fused_done) + list(run(run_cluster, [(np.array([n]), cut, False, tilt) for n in refused]))
        timing["cluster_direct_hubs"] = sum(p[3] for p in parts)
        timing["union_clusters"] = sum(p[5] == "faces" for p in parts)
        mesh = _solid.mesh_union_volume() if mesh_future is None else mesh_future.result()
        timing["hubs_s"] = round(time.perf_counter() - t, 2)
    finally:
        if pool is not None:
            pool.shutdown()
    t = time.perf_counter()
    faces = [f for text, _, _ in direct_done for f in _solid.subshapes(_solid._from_brep(text), TopAbs_FACE)]
    shape = sew_clusters([_solid._from_brep(p[0]) for p in parts], faces)
    volume = sum(p[4] for p in parts) + sum(v for _, _, v in direct_done)
    timing["sew_s"] = round(time.perf_counter() - t, 2)
    return shape, volume, mesh, timing
