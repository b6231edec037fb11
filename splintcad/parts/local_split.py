"""The split done where it changes something: one general fuse of the faces near the holders and the gap.

The lattice solid (:func:`splintcad.brep.solid.build_solid`) has thousands of
faces, and a boolean of the whole solid with the holders and the split planes
processes every one of them. But a face far from every holder and from the
split gap ends up unchanged in ``top`` or ``bottom``. So only the *local* faces
(bounding box within ``BOX_TOLERANCE_MM`` of a holder, of a re-cut hole, or of the
gap slab) go into one OCCT general fuse (``BOPAlgo_Builder``) with the holders,
their cutters and the two planes at +/- gap/2; it only splits faces where they
cross. Every split face is then kept or dropped by one point inside it, the
same way as a cluster's hub faces (:mod:`splintcad.brep.hub_cluster`):

- a lattice face piece stays where it is outside every holder and cutter;
- a holder face piece where it is outside the lattice (bars and node spheres
  tested in closed form), or on a hole wall (shared with its cutter);
- a cutter face piece, turned inside out, where it lies inside the lattice
  (a bar running through a hole);
- a plane piece (a cap) where it lies inside the lattice or a holder and
  outside every cutter: the planar end face of a part;
- and any piece inside the gap slab goes to the gap (removed material).

The local faces fall into groups that can be fused each on its own
(:func:`split_groups`: the faces near a holder with it, faces whose shared edge a
tool may split together); the groups are dealt into :data:`SPLIT_JOBS` general
fuses that run side by side, each in a process forked for it, and a piece of a
plane on its outer rim is never a cap (it surrounds the other jobs' sections).
A job sends back its new faces as binary BRep and which of their edges and
vertices are the local faces' own; here those are put back in place of their
copies (with their curves on the new faces' surfaces), so the far faces and
the kept pieces share their edges (a general fuse keeps an edge it does not
split) and each side's faces close into shells without sewing; every edge must
bound exactly two faces of a side. Each shell becomes a solid; per side the
largest is the part and the others are crumbs.

Checks (a failure raises :class:`LocalSplitError`, a ``StageError``, and the caller
falls back to the whole-solid booleans of :mod:`splintcad.parts.split`): a
classification point within ``CLASSIFY_TOLERANCE_MM`` of another solid's
boundary; an edge of a side bounding other than two faces; a part whose faces
bound no positive volume; a new face that ``BRepCheck`` finds invalid. The volumes come
from the same faces: the unsplit volume (lattice, holders, re-cut holes, no gap)
and the gap are sums over the split pieces, the parts' volumes over their
faces (the far ones integrated to 1e-3 each, which puts a part's volume within
about 1e-5 of an exact integration: a weight to the milligram), so the
balance unsplit = top + bottom + gap + crumbs checks that the pieces of every
local face add up to that face.

All lengths mm, volumes mm^3.
"""

from __future__ import annotations

import math
import multiprocessing
import time
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, wait
from dataclasses import dataclass, field, replace

import numpy as np
from OCP.BOPAlgo import BOPAlgo_Builder
from OCP.BOPTools import BOPTools_AlgoTools3D
from OCP.Bnd import Bnd_Box
from OCP.BRep import BRep_Builder, BRep_Tool
from OCP.BRepAdaptor import BRepAdaptor_Curve, BRepAdaptor_Surface
from OCP.BRepBndLib import BRepBndLib
from OCP.BRepBuilderAPI import BRepBuilderAPI_MakeFace, BRepBuilderAPI_MakeSolid
from OCP.BRepCheck import BRepCheck_Analyzer
from OCP.BRepClass3d import BRepClass3d_SolidClassifier
from OCP.BRepExtrema import BRepExtrema_DistShapeShape
from OCP.BRepGProp import BRepGProp_Domain, BRepGProp_Face, BRepGProp_Vinert
from OCP.BRepTools import BRepTools_ReShape
from OCP.BRepTopAdaptor import BRepTopAdaptor_FClass2d
from OCP.GeomAbs import (GeomAbs_Circle, GeomAbs_Cone, GeomAbs_Cylinder, GeomAbs_Ellipse, GeomAbs_Line, GeomAbs_Plane,
                         GeomAbs_Sphere)
from OCP.GeomAPI import GeomAPI_ProjectPointOnSurf
from OCP.gp import gp_Dir, gp_Pln, gp_Pnt, gp_Pnt2d
from OCP.IntTools import IntTools_Context
from OCP.TopAbs import (TopAbs_EDGE, TopAbs_FACE, TopAbs_FORWARD, TopAbs_IN, TopAbs_ON, TopAbs_OUT, TopAbs_REVERSED,
                        TopAbs_VERTEX)
from OCP.TopExp import TopExp, TopExp_Explorer
from OCP.TopoDS import TopoDS, TopoDS_Iterator, TopoDS_Shape, TopoDS_Shell
from OCP.TopTools import TopTools_IndexedDataMapOfShapeListOfShape, TopTools_IndexedMapOfShape, TopTools_ListOfShape
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from ..brep.bars import BarSet, bar_trims
from ..brep.occ import compound, from_binary, subshapes, to_binary
from ..brep.workers import default_workers, fork_pool
from ..errors import StageError

#: Faces whose bounding box comes this close (mm) to a holder, a cutter or the gap slab are local.
BOX_TOLERANCE_MM = 0.05
#: A classification point this close (mm) to another solid's boundary cannot be classified.
CLASSIFY_TOLERANCE_MM = 1e-6
#: Relative error bound of the volume integrals of the curved local faces and their pieces (adaptive;
#: planar ones by OCCT's fixed Gauss rule, which is exact to about 1e-10 mm^3 on them).
PIECE_REL_ERROR = 1e-3
#: The same for the lattice's faces when the B-rep builder did not measure them (most of the faces).
FAR_REL_ERROR = 1e-3


class LocalSplitError(StageError):
    """A check of the local split failed; ``holders`` are the holders (indices) whose faces are
    involved, when known: moving them a little usually clears a tangency."""

    def __init__(self, problem: str, holders: Sequence[int] = ()):
        super().__init__(problem)
        self.holders = tuple(sorted(set(holders)))


@dataclass(frozen=True, eq=False)
class LocalSplit:
    """The two parts of a split made by one local general fuse (mm, mm^3).

    top, bottom: one solid each (OCCT shapes).
    volumes: ``{"top": ..., "bottom": ...}``, from their faces.
    unsplit_volume_mm3: lattice united with the holders, holes re-cut, no gap.
    gap_volume_mm3: material removed by the gap slab.
    dropped: per part, the volumes of the loose fragments dropped.
    local_faces: lattice faces that went into the fuse (of ``lattice_faces``).
    unfused: the holders (indices) no part of which lies inside the lattice: not fused to it.
    near_faces: per part, its faces made by the fuse (all its faces within reach of the gap).
    near_boxes: per part, the boxes ((n, 6) mm) of ``near_faces``, as :func:`face_boxes` (by the jobs).
    apart: per part, :func:`face_separation` of its ``near_faces`` (mm from the plane, signed by side).
    seconds: wall time per step.
    """

    top: TopoDS_Shape
    bottom: TopoDS_Shape
    volumes: dict[str, float]
    unsplit_volume_mm3: float
    gap_volume_mm3: float
    dropped: dict[str, list[float]]
    local_faces: int
    lattice_faces: int
    unfused: tuple[int, ...] = ()
    near_faces: dict[str, list] = field(default_factory=dict, repr=False)
    near_boxes: dict[str, np.ndarray] = field(default_factory=dict, repr=False)
    apart: dict[str, float] = field(default_factory=dict)
    seconds: dict[str, float] = field(default_factory=dict)


# --------------------------------------------------------------------------- small OCCT helpers


def face_boxes(faces: Sequence[TopoDS_Shape]) -> np.ndarray:
    """(n, 6) axis-aligned boxes (min xyz, max xyz) of shapes, mm (OCCT's, tolerances included)."""
    out = np.empty((len(faces), 6))
    for i, f in enumerate(faces):
        box = Bnd_Box()
        BRepBndLib.Add_s(f, box, False)
        out[i, :3] = box.CornerMin().Coord()
        out[i, 3:] = box.CornerMax().Coord()
    return out


def _images(op: BOPAlgo_Builder, shape: TopoDS_Shape) -> list:
    """What the general fuse made of a face: its split parts (oriented as it), or itself."""
    rest, parts = TopTools_ListOfShape(), []
    rest.Assign(op.Modified(shape))
    while rest.Extent():  # emptied from the front: iterating an OCP list raises at its end (slow)
        parts.append(TopoDS.Face_s(rest.First()))
        rest.RemoveFirst()
    return parts if parts else [shape]


def _inner_points(faces: Sequence[TopoDS_Shape], context: IntTools_Context) -> np.ndarray:
    """(n, 3) one point inside each face, mm."""
    pts = np.empty((len(faces), 3))
    for k, face in enumerate(faces):
        p, uv = gp_Pnt(), gp_Pnt2d()
        if BOPTools_AlgoTools3D.PointInFace_s(face, p, uv, context) != 0:
            raise LocalSplitError("local split: no point found inside a split face")
        pts[k] = p.Coord()
    return pts


def _face_volumes(faces: Sequence[TopoDS_Shape], rel_error: float | None) -> np.ndarray:
    """(n,) what each face adds to the volume of a solid it bounds (its cone to the origin), mm^3;
    adaptive to ``rel_error``, or OCCT's fixed Gauss rule for None and for every planar face (a
    boundary integral of lines and conics there: as exact and twice as fast)."""
    origin = gp_Pnt(0.0, 0.0, 0.0)
    out = np.empty(len(faces))
    for k, f in enumerate(faces):
        if rel_error is None or BRepAdaptor_Surface(TopoDS.Face_s(f), False).GetType() == GeomAbs_Plane:
            out[k] = BRepGProp_Vinert(BRepGProp_Face(f, True), BRepGProp_Domain(f), origin).Mass()
        else:
            out[k] = BRepGProp_Vinert(BRepGProp_Face(f, True), BRepGProp_Domain(f), origin, rel_error).Mass()
    return out


def _reversed(face: TopoDS_Shape) -> TopoDS_Shape:
    return TopoDS.Face_s(face.Reversed())


# --------------------------------------------------------------------------- inside tests


def lattice_depth(bars: BarSet, points: np.ndarray) -> np.ndarray:
    """(n,) how deep points lie inside the union of the bars and node spheres (mm, negative outside):
    the largest over the primitives of the least distance to their bounding surfaces. Bars are
    cylinders between their trims (inside the node spheres), as the B-rep builds them."""
    p = np.asarray(points, float).reshape(-1, 3)
    if not len(p):
        return np.zeros(0)
    lo, hi = p.min(axis=0), p.max(axis=0)
    reach = float(max(bars.node_radius.max(), bars.bar_radius.max())) + 1.0
    a, b = bars.nodes[bars.edges[:, 0]], bars.nodes[bars.edges[:, 1]]
    near = np.all((np.maximum(a, b) >= lo - reach) & (np.minimum(a, b) <= hi + reach), axis=1)
    depth = np.full(len(p), -np.inf)
    if near.any():
        ks = np.nonzero(near)[0]
        t0, t1 = bar_trims(bars, ks)
        d = b[ks] - a[ks]
        length = np.linalg.norm(d, axis=1)
        d = d / length[:, None]
        q = p[:, None, :] - a[ks][None]  # (n, m, 3)
        axial = np.einsum("nmk,mk->nm", q, d)
        radial = np.sqrt(np.maximum(np.einsum("nmk,nmk->nm", q, q) - axial ** 2, 0.0))
        piece = np.minimum(np.minimum(bars.bar_radius[ks][None] - radial, axial - t0[None]),
                           (length - t1)[None] - axial)
        depth = np.maximum(depth, piece.max(axis=1))
    close = np.all((bars.nodes >= lo - reach) & (bars.nodes <= hi + reach), axis=1)
    if close.any():
        vs = np.nonzero(close)[0]
        sphere = bars.node_radius[vs][None] - np.linalg.norm(p[:, None, :] - bars.nodes[vs][None], axis=2)
        depth = np.maximum(depth, sphere.max(axis=1))
    return depth


class _Solid:
    """A small solid (a holder, a cutter) and its box, for point-in-solid tests."""

    def __init__(self, shape: TopoDS_Shape):
        self.shape = shape
        self.box = face_boxes([shape])[0]
        self.classifier = BRepClass3d_SolidClassifier(shape)

    def state(self, points: np.ndarray) -> np.ndarray:
        """(n,) where each point lies: ``OUT`` (0), ``IN`` (1) or ``ON`` the boundary (2)."""
        out = np.zeros(len(points), np.int8)
        lo, hi = self.box[:3] - BOX_TOLERANCE_MM, self.box[3:] + BOX_TOLERANCE_MM
        for k in np.nonzero(np.all((points >= lo) & (points <= hi), axis=1))[0].tolist():
            self.classifier.Perform(gp_Pnt(*points[k].tolist()), CLASSIFY_TOLERANCE_MM)
            state = self.classifier.State()
            out[k] = IN if state == TopAbs_IN else ON if state == TopAbs_ON else OUT
        return out


OUT, IN, ON = 0, 1, 2


# --------------------------------------------------------------------------- distance from the split plane


def plane_face(plane, offset_mm: float, half_size_mm: float) -> TopoDS_Shape:
    """A square planar face of the split plane moved ``offset_mm`` along its normal."""
    p = plane.point + offset_mm * plane.normal
    pln = gp_Pln(gp_Pnt(*p.tolist()), gp_Dir(*plane.normal.tolist()))
    return BRepBuilderAPI_MakeFace(pln, -half_size_mm, half_size_mm, -half_size_mm, half_size_mm).Face()


def bbox_radius(shape: TopoDS_Shape, centre: np.ndarray) -> float:
    """How far (mm) the bounding box of ``shape`` reaches from ``centre`` (3,) at most."""
    box = Bnd_Box()
    BRepBndLib.Add_s(shape, box)
    lo, hi = np.array(box.CornerMin().Coord()), np.array(box.CornerMax().Coord())
    return float(np.linalg.norm(np.maximum(np.abs(lo - centre), np.abs(hi - centre))))


def separation(shape: TopoDS_Shape, plane) -> float:
    """Smallest distance (mm) of ``shape`` from the split plane, signed by the side it lies on.

    Exact (OCCT's BRepExtrema against a plane face larger than the shape);
    two parts with separations >= +g and <= -g cannot share any volume.
    """
    size = 2.0 * bbox_radius(shape, plane.point) + 10.0
    dist = BRepExtrema_DistShapeShape(shape, plane_face(plane, 0.0, size))
    if not dist.IsDone():
        raise StageError("distance of a part from the split plane failed")
    vertex = TopoDS.Vertex_s(TopExp_Explorer(shape, TopAbs_VERTEX).Current())
    side = float(plane.signed_distance(np.array(BRep_Tool.Pnt_s(vertex).Coord())))
    return float(np.copysign(dist.Value(), side))


def face_separation(faces: Sequence[TopoDS_Shape], plane, side: int,
                    boxes: np.ndarray | None = None) -> float:
    """:func:`separation` of the part that ``faces`` bound on ``side`` (+1 top, -1 bottom), exact, doing
    the costly distance only where it can decide: a planar face parallel to the split plane lies at
    the distance of any of its points, and a face whose bounding box keeps farther than the nearest of
    those cannot be nearer. Of the rest, a face of a plane, cylinder or cone comes nearest on its
    boundary (the height over the plane is linear along the surface's straight lines), a sphere on its
    boundary or at its point nearest the plane, if that lies in the face; lines, circles and ellipses
    are measured in closed form (:func:`_edge_low`, once per edge). BRepExtrema measures the faces left.
    ``boxes``: the faces' boxes ((n, 6) mm, :func:`face_boxes`), if made already."""
    faces = list(faces)
    n, p0 = np.asarray(plane.normal, float), np.asarray(plane.point, float)
    nearest = float("inf")
    rest, kinds, which = [], [], []
    for k, f in enumerate(faces):
        surface = BRepAdaptor_Surface(f)
        kind = surface.GetType()
        if kind == GeomAbs_Plane:
            normal = np.array(surface.Plane().Axis().Direction().Coord())
            if abs(abs(float(normal @ plane.normal)) - 1.0) < 1e-12:
                vertex = TopoDS.Vertex_s(TopExp_Explorer(f, TopAbs_VERTEX).Current())
                nearest = min(nearest, side * float(plane.signed_distance(np.array(BRep_Tool.Pnt_s(vertex).Coord()))))
                continue
        rest.append(f)
        kinds.append((kind, surface))
        which.append(k)
    if rest:
        boxes = face_boxes(rest) if boxes is None else np.asarray(boxes, float).reshape(-1, 6)[which]
        centre, extent = 0.5 * (boxes[:, :3] + boxes[:, 3:]), 0.5 * (boxes[:, 3:] - boxes[:, :3])
        low = side * ((centre - plane.point) @ plane.normal) - extent @ np.abs(plane.normal)
        measure = []  # faces for BRepExtrema
        seen, lows = TopTools_IndexedMapOfShape(), []  # the edges measured, and their lows
        for f, (kind, surface), lo in zip(rest, kinds, low.tolist()):
            if lo >= nearest:
                continue
            value = None
            if kind in (GeomAbs_Plane, GeomAbs_Cylinder, GeomAbs_Cone, GeomAbs_Sphere):
                edges = []
                for e in subshapes(f, TopAbs_EDGE):  # an edge bounds two of the faces: measured once
                    i = seen.FindIndex(e)
                    if not i:
                        i = seen.Add(e)
                        lows.append(_edge_low(TopoDS.Edge_s(e), n, p0, side))
                    edges.append(lows[i - 1])
                if edges and all(e is not None for e in edges):
                    value = min(edges)
                    if kind == GeomAbs_Sphere:
                        sphere = surface.Sphere()
                        c = np.array(sphere.Location().Coord())
                        lowest = side * float((c - p0) @ n) - sphere.Radius()
                        if lowest < value:
                            q = c - side * sphere.Radius() * n
                            uv = GeomAPI_ProjectPointOnSurf(gp_Pnt(*q.tolist()), BRep_Tool.Surface_s(f))
                            u, v = uv.LowerDistanceParameters()
                            state = BRepTopAdaptor_FClass2d(TopoDS.Face_s(f), 1e-7).Perform(gp_Pnt2d(u, v), True)
                            if state != TopAbs_OUT:
                                value = lowest
            if value is None:
                measure.append(f)
            else:
                nearest = min(nearest, value)
        if measure:
            nearest = min(nearest, side * separation(compound(measure), plane))
    return side * nearest


def _edge_low(edge, normal: np.ndarray, point: np.ndarray, side: int) -> float | None:
    """The least height (mm, times ``side``) over the plane (``normal``, ``point``) along a line, circle
    or ellipse edge, exact (an arc's ``h0 + A cos t + B sin t`` at its minimum, if in its range, or
    an end), or at a degenerate edge's point; None for other curves."""
    def height(p) -> float:
        return side * float((np.array(p.Coord()) - point) @ normal)

    if BRep_Tool.Degenerated_s(edge):  # a sphere's pole: one point
        return height(BRep_Tool.Pnt_s(TopExp.FirstVertex_s(edge)))
    curve = BRepAdaptor_Curve(edge)
    kind = curve.GetType()
    if kind not in (GeomAbs_Line, GeomAbs_Circle, GeomAbs_Ellipse):
        return None
    t0, t1 = curve.FirstParameter(), curve.LastParameter()

    ends = min(height(curve.Value(t0)), height(curve.Value(t1)))
    if kind == GeomAbs_Line:
        return ends
    if kind == GeomAbs_Circle:
        conic = curve.Circle()
        a = b = conic.Radius()
    else:
        conic = curve.Ellipse()
        a, b = conic.MajorRadius(), conic.MinorRadius()
    frame = conic.Position()  # point(t) = centre + a cos t X + b sin t Y
    big_a = side * a * float(np.array(frame.XDirection().Coord()) @ normal)
    big_b = side * b * float(np.array(frame.YDirection().Coord()) @ normal)
    t_min = math.atan2(-big_b, -big_a)
    t_min = t0 + (t_min - t0) % (2.0 * math.pi)
    if t_min <= t1:
        return min(ends, height(conic.Location()) - math.hypot(big_a, big_b))
    return ends


# --------------------------------------------------------------------------- the split


def _components(faces: list, holder_boxes: np.ndarray | None = None) -> list[list]:
    """The faces grouped into closed pieces (connected by shared edges). Raises LocalSplitError
    unless every edge bounds exactly two of them (a pole's degenerate edge one), naming the
    holders whose ``holder_boxes`` ((h, 6), grown by 1 mm) hold such an edge."""
    comp = compound(faces)
    uses, index = TopTools_IndexedDataMapOfShapeListOfShape(), TopTools_IndexedMapOfShape()
    TopExp.MapShapesAndAncestors_s(comp, TopAbs_EDGE, TopAbs_FACE, uses)
    for f in faces:
        index.Add(f)
    rows, cols, bad = [], [], []
    for i in range(1, uses.Extent() + 1):
        around = uses.FindFromIndex(i)
        count = around.Extent()
        if count == 2:
            rows.append(index.FindIndex(around.First()) - 1)
            cols.append(index.FindIndex(around.Last()) - 1)
            continue
        edge = TopoDS.Edge_s(uses.FindKey(i))
        if count == 1 and BRep_Tool.Degenerated_s(edge):
            continue
        curve = BRepAdaptor_Curve(edge)
        bad.append((count, curve.Value(0.5 * (curve.FirstParameter() + curve.LastParameter())).Coord()))
    if bad:
        at = np.array([p for _, p in bad])
        near = _holders_at(holder_boxes, at)
        raise LocalSplitError(f"local split: {len(bad)} edges of a part bound other than two faces "
                              f"(the first {bad[0][0]}, at {np.round(at[0], 2).tolist()})", near)
    n = index.Extent()
    if n != len(faces):
        raise LocalSplitError("local split: a face appears twice in a part")
    _, label = connected_components(coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(n, n)), directed=False)
    groups: dict[int, list] = {}
    for f, g in zip(faces, label.tolist()):
        groups.setdefault(g, []).append(f)
    return [groups[g] for g in sorted(groups)]


def _holders_at(holder_boxes: np.ndarray | None, points: np.ndarray, ids: Sequence[int] | None = None) -> list[int]:
    """The holders whose boxes (grown by 1 mm) hold any of the points (their ``ids``, default 0, 1, ...)."""
    if holder_boxes is None:
        return []
    ids = list(range(len(holder_boxes))) if ids is None else list(ids)
    return [ids[k] for k, box in enumerate(holder_boxes)
            if np.all((points >= box[:3] - 1.0) & (points <= box[3:] + 1.0), axis=1).any()]


def _solid(faces: list) -> TopoDS_Shape:
    """The solid bounded by closed faces (every edge bounds two: :func:`_components`) oriented
    outwards: the caller has checked that the volume they bound is positive. (``BRepLib.
    OrientClosedSolid`` would classify a point against the whole part, a tenth of a second.)"""
    builder, shell = BRep_Builder(), TopoDS_Shell()
    builder.MakeShell(shell)
    for f in faces:
        builder.Add(shell, f)
    shell.Closed(True)
    return BRepBuilderAPI_MakeSolid(shell).Solid()


def _slab_hit(boxes: np.ndarray, p0: np.ndarray, n: np.ndarray, half: float) -> np.ndarray:
    """(k,) which boxes ((k, 6), mm) reach into the gap slab |(x - p0) . n| <= half (within the tolerance)."""
    c, e = 0.5 * (boxes[:, :3] + boxes[:, 3:]), 0.5 * (boxes[:, 3:] - boxes[:, :3])
    hc, hr = (c - p0) @ n, e @ np.abs(n)
    return (hc - hr < half + BOX_TOLERANCE_MM) & (hc + hr > -half - BOX_TOLERANCE_MM)


def _touch(boxes: np.ndarray, box: np.ndarray) -> np.ndarray:
    """(k,) which boxes ((k, 6)) touch ``box`` (6,) within the tolerance."""
    return np.all((boxes[:, :3] <= box[3:] + BOX_TOLERANCE_MM) & (boxes[:, 3:] >= box[:3] - BOX_TOLERANCE_MM), axis=1)


def split_groups(local_faces: Sequence[TopoDS_Shape], tool_boxes: Sequence[np.ndarray], p0: np.ndarray,
                 n: np.ndarray, half: float) -> list[tuple[list[int], list[int]]]:
    """The local faces and the holders in groups that a general fuse can split each on its own:
    ``[(face indices, holder indices), ...]``, ordered by their first face.

    A face near a holder (``tool_boxes[k]``: the boxes, (m, 6) mm, of holder k and its cutter)
    goes with it; two faces go together when the edge they share may be split (its box reaches
    into the gap slab or a holder's), so that both split it at the same vertices; holders whose
    boxes touch go together. Then no tool of one group reaches a face of another, and every cap
    (a region of a split plane inside the lattice) is bounded by one group's faces."""
    m, h = len(local_faces), len(tool_boxes)
    parent = list(range(m + h))

    def find(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    def union(i: int, j: int) -> None:
        a, b = find(i), find(j)
        if a != b:
            parent[max(a, b)] = min(a, b)

    lb = face_boxes(local_faces)
    for k, boxes in enumerate(tool_boxes):
        for box in boxes:
            for j in np.nonzero(_touch(lb, box))[0].tolist():
                union(j, m + k)
        for k2 in range(k):
            if any(_touch(tool_boxes[k2], box).any() for box in boxes):
                union(m + k2, m + k)
    uses, index = TopTools_IndexedDataMapOfShapeListOfShape(), TopTools_IndexedMapOfShape()
    TopExp.MapShapesAndAncestors_s(compound(local_faces), TopAbs_EDGE, TopAbs_FACE, uses)
    for f in local_faces:
        index.Add(f)
    pairs, edges = [], []
    for i in range(1, uses.Extent() + 1):
        around = uses.FindFromIndex(i)
        if around.Extent() == 2:
            pairs.append((index.FindIndex(around.First()) - 1, index.FindIndex(around.Last()) - 1))
            edges.append(uses.FindKey(i))
    if edges:
        eb = face_boxes(edges)
        split = _slab_hit(eb, p0, n, half)
        for boxes in tool_boxes:
            for box in boxes:
                split |= _touch(eb, box)
        for (a, b), s in zip(pairs, split.tolist()):
            if s:
                union(a, b)
    groups: dict[int, tuple[list[int], list[int]]] = {}
    for i in range(m + h):
        g = groups.setdefault(find(i), ([], []))
        (g[0] if i < m else g[1]).append(i if i < m else i - m)
    return [g for _, g in sorted(groups.items())]


#: The local split's groups are fused in this many jobs (each in a process of its own), whatever the
#: number of worker processes: the same input gives the same parts on any machine.
SPLIT_JOBS = 2


def _jobs(groups: list[tuple[list[int], list[int]]], tool_faces: Sequence[int], count: int) -> list[tuple[list, list]]:
    """The groups dealt into ``count`` jobs of about equal work (a lattice face counts 1, a holder's
    face 0.3), largest first: ``[(face indices, holder indices), ...]``, each sorted."""
    cost = [len(f) + 0.3 * sum(tool_faces[k] for k in hs) for f, hs in groups]
    jobs: list[tuple[list, list]] = [([], []) for _ in range(min(count, len(groups)))]
    load = [0.0] * len(jobs)
    for g in sorted(range(len(groups)), key=lambda g: (-cost[g], g)):
        j = int(np.argmin(load))
        load[j] += cost[g]
        jobs[j][0].extend(groups[g][0])
        jobs[j][1].extend(groups[g][1])
    return [(sorted(f), sorted(hs)) for f, hs in jobs]


@dataclass(eq=False)
class _Kept:
    """What one general fuse keeps of its faces (see :func:`_fuse_keep`).

    pieces: the new faces it keeps (split lattice faces, holder and cutter pieces), oriented for the union.
    side, from_lattice, volume: per piece, +1 top / -1 bottom / 0 gap; from a lattice face; mm^3.
    caps, cap_volumes: per plane (0: +half, 1: -half), the caps (outward) and their volumes.
    whole: (local face index, side) of the lattice faces it keeps unsplit (as they are).
    dropped_mm3: the volume the lattice faces (and pieces) it drops added to the lattice's.
    fused: the holders with a piece inside the lattice.
    boxes: the boxes ((n, 6) mm) of the pieces, then of the caps (plane 0's, then 1's).
    apart: per side (+1, -1), :func:`face_separation` of the pieces, caps and whole faces of that side.
    seconds: wall time per step.
    """

    pieces: list
    side: np.ndarray
    from_lattice: np.ndarray
    volume: np.ndarray
    caps: list
    cap_volumes: list
    whole: list
    dropped_mm3: float
    fused: set
    boxes: np.ndarray
    apart: dict
    seconds: dict


def _fuse_keep(local_faces: Sequence[TopoDS_Shape], face_ids: Sequence[int], holder_ids: Sequence[int],
               holders: Sequence[TopoDS_Shape], cutters: Sequence[TopoDS_Shape | None], bars: BarSet,
               plane, half: float, size: float, known_volumes: np.ndarray | None, local_boxes: np.ndarray,
               threads: bool = True) -> _Kept:
    """One general fuse of the local faces ``face_ids`` with the holders ``holder_ids`` (their cutters)
    and the two planes at ``half`` either side of ``plane`` (squares ``2 size`` wide), and which of its
    pieces the union keeps, with their volumes, boxes and distances from the plane (what the checks
    ask of them, measured here beside the other jobs). ``known_volumes`` (per local face, mm^3, NaN
    unknown) serve the faces left whole; ``local_boxes`` ((m, 6) mm) are the local faces' boxes.
    ``threads``: OCCT's own threads (not in a forked process: its thread pool stays behind)."""
    times: dict[str, float] = {}
    t, cpu = time.perf_counter(), time.process_time()
    n, p0 = np.asarray(plane.normal, float), np.asarray(plane.point, float)
    mine = [local_faces[j] for j in face_ids]
    lb = face_boxes(mine) if mine else np.zeros((0, 6))
    holder_solids = {k: _Solid(holders[k]) for k in holder_ids}
    cutter_solids = {k: _Solid(cutters[k]) for k in holder_ids if cutters[k] is not None}
    holder_boxes = np.array([holder_solids[k].box for k in holder_ids]).reshape(-1, 6)
    planes = []
    for off in (half, -half):
        q = p0 + off * n
        planes.append(BRepBuilderAPI_MakeFace(gp_Pln(gp_Pnt(*q.tolist()), gp_Dir(*n.tolist())),
                                              -size, size, -size, size).Face())

    def near(shape, cutter: _Solid | None) -> tuple[list, list[bool]]:
        # Of a holder's faces only those near a local lattice face, the slab or its cutter (which
        # splits its faces on a shared hole wall) can be split: the others (and their edges) stay out.
        sf = subshapes(shape, TopAbs_FACE)
        boxes = face_boxes(sf)
        touch = np.all((boxes[:, None, :3] <= lb[None, :, 3:] + BOX_TOLERANCE_MM)
                       & (boxes[:, None, 3:] >= lb[None, :, :3] - BOX_TOLERANCE_MM), axis=2).any(axis=1)
        if cutter is not None:
            touch |= _touch(boxes, cutter.box)
        return sf, (_slab_hit(boxes, p0, n, half) | touch).tolist()

    tool_faces = [("holder", k, near(holders[k], cutter_solids.get(k))) for k in holder_ids] + \
                 [("cutter", k, (subshapes(cutters[k], TopAbs_FACE), [True] * len(subshapes(cutters[k], TopAbs_FACE))))
                  for k in holder_ids if cutters[k] is not None]
    op = BOPAlgo_Builder()
    op.AddArgument(compound(mine))
    for _, _, (sf, split) in tool_faces:
        op.AddArgument(compound([f for f, s in zip(sf, split) if s]))
    for f in planes:
        op.AddArgument(f)
    op.SetRunParallel(threads)
    op.SetUseOBB(True)
    op.Perform()
    if op.HasErrors():
        raise LocalSplitError("local split: OCCT's general fuse failed")
    times["fuse"] = time.perf_counter() - t

    t = time.perf_counter()
    # Every split piece once, with where it came from: ("lattice", -1), ("holder", k), ("cutter", k), ("cap", k).
    pieces = TopTools_IndexedMapOfShape()
    origin: dict[int, set] = {}
    whole: dict[int, int] = {}  # piece index -> the local lattice face it is, unsplit

    aside = set()  # pieces that are tool faces kept out of the fuse (as they are)

    def add(face, tag, split=True):
        images = _images(op, face) if split else [face]
        for part in images:
            i = pieces.Add(part)
            origin.setdefault(i, set()).add(tag)
            if not split:
                aside.add(i - 1)
        return i if len(images) == 1 and images[0] is face else None

    for j, f in zip(face_ids, mine):
        i = add(f, ("lattice", -1))
        if i is not None:
            whole[i - 1] = j
    for kind, k, (sf, split) in tool_faces:
        for f, s in zip(sf, split):
            add(f, (kind, k), s)
    for k, f in enumerate(planes):
        add(f, ("cap", k))
    count = pieces.Extent()
    parts = [TopoDS.Face_s(pieces.FindKey(i)) for i in range(1, count + 1)]
    tags = [origin[i] for i in range(1, count + 1)]
    pts = _inner_points(parts, IntTools_Context())
    h = (pts - p0) @ n
    depth = lattice_depth(bars, pts)
    # Each piece against every holder and cutter but the ones it comes from (it is on their boundary):
    # the deepest state over them (ON beats IN beats OUT).
    in_holder, in_cutter = np.zeros(count, np.int8), np.zeros(count, np.int8)
    for kind, solids, states in (("holder", holder_solids, in_holder), ("cutter", cutter_solids, in_cutter)):
        for k, sol in solids.items():
            others = np.array([(kind, k) not in tg for tg in tags])
            states[others] = np.maximum(states[others], sol.state(pts[others]))
    kinds = [{k for k, _ in tg} for tg in tags]
    # A lattice, holder or cutter piece's point is tested against the lattice; it may not lie on its boundary.
    on_lattice = (np.abs(depth) < CLASSIFY_TOLERANCE_MM) & np.array(["lattice" not in k for k in kinds])
    if on_lattice.any():
        raise LocalSplitError("local split: a split face lies on the lattice's boundary",
                              _holders_at(holder_boxes, pts[on_lattice], holder_ids))
    times["classify"] = time.perf_counter() - t

    t = time.perf_counter()
    inside_lattice = depth > 0
    # The pieces of a plane on its outer rim lie around every section: outside the lattice (their
    # inner points may fall in a bar of another job's faces, which this fuse did not cut out).
    rim = TopTools_IndexedMapOfShape()
    for f in planes:
        for e in subshapes(f, TopAbs_EDGE):
            rest = TopTools_ListOfShape()
            rest.Assign(op.Modified(e))
            if not rest.Extent():
                rim.Add(e)
            while rest.Extent():
                rim.Add(rest.First())
                rest.RemoveFirst()
    outer = {i for i, kind in enumerate(kinds)
             if "cap" in kind and any(rim.Contains(e) for e in subshapes(parts[i], TopAbs_EDGE))}
    new, sides, lat, whole_kept, caps = [], [], [], [], {0: [], 1: []}
    dropped_faces, dropped_known, fused_in = [], 0.0, []
    fused = set()
    for i, (face, kind) in enumerate(zip(parts, kinds)):
        if "cap" in kind:
            if len(kind) > 1 or in_holder[i] == ON or in_cutter[i] == ON:
                raise LocalSplitError("local split: a face lies in a split plane",
                                      _holders_at(holder_boxes, pts[i:i + 1], holder_ids))
            k = next(iter(tags[i]))[1]
            if i not in outer and (inside_lattice[i] or in_holder[i] == IN) and in_cutter[i] == OUT:
                caps[k].append(_reversed(face) if k == 0 else face)  # outward: towards the gap
            continue
        if "holder" in kind and inside_lattice[i]:
            fused.update(k for kd, k in tags[i] if kd == "holder")
        if "holder" in kind and ("cutter" in kind or in_cutter[i] == ON):
            # A hole wall (shared with the cutter): bounds the hole wherever it is.
            keep, oriented = True, face
        elif "holder" in kind:
            keep, oriented = not inside_lattice[i] and in_cutter[i] == OUT and in_holder[i] == OUT, face
            if in_holder[i] == ON:
                raise LocalSplitError("local split: two holders touch",
                                      _holders_at(holder_boxes, pts[i:i + 1], holder_ids))
        elif "cutter" in kind:
            # Inside the lattice: a bar through a hole; on a holder: the holder's own hole wall.
            keep, oriented = (inside_lattice[i] or in_holder[i] == IN) and in_cutter[i] == OUT, _reversed(face)
        else:  # the lattice
            if in_holder[i] == ON or in_cutter[i] == ON:
                raise LocalSplitError("local split: a lattice face touches a holder without crossing it",
                                      _holders_at(holder_boxes, pts[i:i + 1], holder_ids))
            keep, oriented = in_holder[i] == OUT and in_cutter[i] == OUT, face
        side = 0 if abs(h[i]) < half else (1 if h[i] > 0 else -1)
        known = i in whole and known_volumes is not None and not np.isnan(known_volumes[whole[i]])
        if keep and i in whole:
            whole_kept.append((whole[i], side))
        elif keep:
            new.append(oriented)
            sides.append(side)
            lat.append("lattice" in kind)
            fused_in.append(i not in aside)
        elif "lattice" in kind:
            if known:
                dropped_known += float(known_volumes[whole[i]])
            else:
                dropped_faces.append(face)
    times["keep"] = time.perf_counter() - t

    t = time.perf_counter()
    volume = _face_volumes(new, PIECE_REL_ERROR)
    cap_volumes = [_face_volumes(caps[k], PIECE_REL_ERROR) for k in (0, 1)]
    dropped = dropped_known + float(_face_volumes(dropped_faces, PIECE_REL_ERROR).sum())
    times["piece_volumes"] = time.perf_counter() - t
    t = time.perf_counter()
    made = [f for f, fuse in zip(new, fused_in) if fuse] + caps[0] + caps[1]  # a tool's other faces are its own
    if not BRepCheck_Analyzer(compound(made), True, threads).IsValid():
        raise LocalSplitError("local split: BRepCheck finds a split face invalid")
    times["check"] = time.perf_counter() - t
    t = time.perf_counter()
    boxes = face_boxes(new + caps[0] + caps[1]).reshape(-1, 6)
    cap_rows = [np.arange(len(new), len(new) + len(caps[0])), np.arange(len(new) + len(caps[0]), len(boxes))]
    side_of = np.array(sides, int)
    apart = {}
    for sign, c in ((1, 0), (-1, 1)):
        rows = np.nonzero(side_of == sign)[0]
        whole_ids = [j for j, s in whole_kept if s == sign]
        apart[sign] = face_separation([new[i] for i in rows.tolist()] + [local_faces[j] for j in whole_ids] + caps[c],
                                      plane, sign, np.concatenate([boxes[rows], local_boxes[whole_ids].reshape(-1, 6),
                                                                   boxes[cap_rows[c]]]))
    times["separation"] = time.perf_counter() - t
    times["job_cpu"] = time.process_time() - cpu
    return _Kept(new, side_of, np.array(lat, bool), volume, [caps[0], caps[1]], cap_volumes,
                 whole_kept, dropped, fused, boxes, apart, times)




# --------------------------------------------------------------------------- the jobs in processes

_JOB: dict | None = None  # what the forked job processes of the running split read (see _run_jobs)


def _job_out(kept: _Kept, edges: TopTools_IndexedMapOfShape, vertices: TopTools_IndexedMapOfShape) -> tuple:
    """A job's result for the parent: its new faces as one binary BRep and, for each of their edges and
    vertices that is one of the local faces' own (``edges``, ``vertices``), which one (1-based; with
    the orientation it has, and the tolerance the fuse left it), so the parent puts its own back."""
    faces = kept.pieces + kept.caps[0] + kept.caps[1]
    comp = compound(faces)
    links = []
    for kind, known in ((TopAbs_EDGE, edges), (TopAbs_VERTEX, vertices)):
        here = TopTools_IndexedMapOfShape()
        TopExp.MapShapes_s(comp, kind, here)
        rows = []
        for i in range(1, here.Extent() + 1):
            sub = here.FindKey(i)
            j = known.FindIndex(sub)
            # A pole's degenerate edge bounds one face only: its copy stays (on its own vertex).
            if j and not (kind == TopAbs_EDGE and BRep_Tool.Degenerated_s(TopoDS.Edge_s(sub))):
                tol = BRep_Tool.Tolerance_s(TopoDS.Edge_s(sub) if kind == TopAbs_EDGE else TopoDS.Vertex_s(sub))
                rows.append((i, j, sub.Orientation() == known.FindKey(j).Orientation(), tol))
        links.append(rows)
    meta = replace(kept, pieces=len(kept.pieces), caps=[len(kept.caps[0]), len(kept.caps[1])])
    return to_binary(comp), links, meta


def _split_job(k: int) -> tuple:
    """Job ``k`` of the running split (in a forked process): ``("ok", ...)`` or ``("error", problem, holders)``."""
    job = _JOB
    face_ids, holder_ids = job["jobs"][k]
    try:
        kept = _fuse_keep(job["local_faces"], face_ids, holder_ids, job["holders"], job["cutters"], job["bars"],
                          job["plane"], job["half"], job["size"], job["known"], job["local_boxes"], threads=False)
    except LocalSplitError as exc:
        return ("error", exc.problem, exc.holders)
    return ("ok",) + _job_out(kept, job["edges"], job["vertices"])


def _job_in(out: tuple, edges: TopTools_IndexedMapOfShape,
            vertices: TopTools_IndexedMapOfShape) -> tuple[_Kept, list, list, Callable[[], None]]:
    """The parent's :class:`_Kept` of a job's result: its faces read back, with this process's own edges
    and vertices of the local faces in place of their copies; with the faces that got own edges or
    vertices, each own edge and vertex with the tolerance the job checked them at (see
    :func:`_recheck`), and a function that then raises the own edges' and vertices' tolerances to the
    job's and gives the own edges their curves on the new faces. Reading a job is the same whenever it
    is done; that function changes the shared edges, so the jobs' are called in job order."""
    if out[0] == "error":
        raise LocalSplitError(out[1], out[2])
    _, data, links, meta = out
    comp = from_binary(data)
    reshape = BRepTools_ReShape()
    copies = TopTools_IndexedMapOfShape()  # the copies of own edges, and the own edge of each
    owners, seen, raises = [], [], []
    for (kind, known), rows in zip(((TopAbs_EDGE, edges), (TopAbs_VERTEX, vertices)), links):
        here = TopTools_IndexedMapOfShape()
        TopExp.MapShapes_s(comp, kind, here)
        for i, j, same, tol in rows:
            own, copy = known.FindKey(j), here.FindKey(i)
            reshape.Replace(copy, own if same else own.Reversed())
            own = TopoDS.Edge_s(own) if kind == TopAbs_EDGE else TopoDS.Vertex_s(own)
            if kind == TopAbs_EDGE:
                copies.Add(copy)
                owners.append(own)
            seen.append((own, tol))
            raises.append((kind == TopAbs_EDGE, own, tol))
    # An own edge needs its curve on each new face's surface (a copy read back: another handle).
    curves = []  # (own edge as oriented, the curve(s) on the face, face)
    for face in _children(comp):
        face = TopoDS.Face_s(face)
        for e in subshapes(face, TopAbs_EDGE):
            k = copies.FindIndex(e)
            if not k:
                continue
            edge, own = TopoDS.Edge_s(e), owners[k - 1]
            if BRep_Tool.IsClosed_s(edge, face):
                c1 = BRep_Tool.CurveOnSurface_s(TopoDS.Edge_s(edge.Oriented(TopAbs_FORWARD)), face, 0.0, 0.0)
                c2 = BRep_Tool.CurveOnSurface_s(TopoDS.Edge_s(edge.Oriented(TopAbs_REVERSED)), face, 0.0, 0.0)
                curves.append((TopoDS.Edge_s(own.Oriented(TopAbs_FORWARD)), (c1, c2), face))
            else:
                curve = BRep_Tool.CurveOnSurface_s(edge, face, 0.0, 0.0)
                if curve is not None:
                    curves.append((own, (curve,), face))
    copied = _children(comp)
    faces = [TopoDS.Face_s(f) for f in _children(reshape.Apply(comp))]
    changed = [f for f, c in zip(faces, copied) if not f.IsSame(c)]

    def put() -> None:
        builder = BRep_Builder()
        for is_edge, own, tol in raises:
            if tol > BRep_Tool.Tolerance_s(own):
                if is_edge:
                    builder.UpdateEdge(own, tol)
                else:
                    builder.UpdateVertex(own, tol)
        for own, on_face, face in curves:
            builder.UpdateEdge(own, *on_face, face, BRep_Tool.Tolerance_s(own))

    a, b = meta.pieces, meta.pieces + meta.caps[0]
    return replace(meta, pieces=faces[:a], caps=[faces[a:b], faces[b:]]), changed, seen, put


def _recheck(merged: list[tuple[_Kept, list, list]]) -> None:
    """BRepCheck again the faces of each job that got own edges or vertices, where one of those is now
    more tolerant than the job checked it at (another job raised it). Elsewhere such a face is what the
    job checked: the own edges and vertices are the ones the forked job's faces had (its copies of them
    exact, read back from binary BRep), with the same curves on the same surfaces and tolerances."""
    for _, changed, seen in merged:
        raised = any(BRep_Tool.Tolerance_s(own) > tol for own, tol in seen)
        if changed and raised and not BRepCheck_Analyzer(compound(changed), True, False).IsValid():
            raise LocalSplitError("local split: BRepCheck finds a split face invalid with its edges put back")


def _children(shape: TopoDS_Shape) -> list:
    out, it = [], TopoDS_Iterator(shape)
    while it.More():
        out.append(it.Value())
        it.Next()
    return out


def _run_jobs(count: int, edges: TopTools_IndexedMapOfShape,
              vertices: TopTools_IndexedMapOfShape) -> tuple[list[tuple[_Kept, list, list]], float]:
    """:func:`_split_job` 0 .. count-1, each in a process forked for it alone (so no job sees what
    another's fuse did to the shapes), at most ``default_workers()`` at a time: their :func:`_job_in`
    (read as each is done, while the others run; put in place in job order) and the wall time (s)
    until the last was done."""
    t = time.perf_counter()
    workers = max(1, default_workers())
    results: list = [None] * count
    pending, running, done = list(range(count)), {}, 0.0
    try:
        while pending or running:
            while pending and len(running) < workers:
                k = pending.pop(0)
                pool = fork_pool(1)
                running[pool.submit(_split_job, k)] = (k, pool)
            finished, _ = wait(running, return_when=FIRST_COMPLETED)
            for future in sorted(finished, key=lambda f: running[f][0]):
                k, pool = running.pop(future)
                out = future.result()
                done = time.perf_counter() - t
                pool.shutdown()
                results[k] = _job_in(out, edges, vertices)
    finally:
        for _, pool in running.values():
            pool.shutdown()
    for _, _, _, put in results:
        put()
    return [r[:3] for r in results], done


def split_local(lattice: TopoDS_Shape, bars: BarSet, holders: Sequence[TopoDS_Shape],
                cutters: Sequence[TopoDS_Shape | None], plane, gap_mm: float,
                max_fragment_fraction: float = 0.01, face_volumes: np.ndarray | None = None,
                jobs: int | None = None) -> LocalSplit:
    """``lattice`` (a solid of ``bars``) united with ``holders``, each holder's cutter (or None) cut out
    again, and split into top (+normal side of ``plane``) and bottom with a slab ``gap_mm`` thick removed.

    Each side keeps its largest solid; smaller ones (crumbs, below ``max_fragment_fraction`` of it)
    are dropped and reported. ``face_volumes`` (mm^3, optional): what each face of ``lattice`` (in
    ``subshapes(lattice, TopAbs_FACE)`` order) adds to its volume, as the B-rep builder measured it.
    The local faces are fused in :func:`split_groups`, dealt into ``jobs`` (default
    :data:`SPLIT_JOBS`) general fuses run side by side in forked processes; with one group, or
    ``jobs=1``, or where processes cannot be forked, in one fuse here.
    Raises :class:`LocalSplitError` (a :class:`StageError`) when a check fails (see the module).
    """
    global _JOB
    if gap_mm <= 0:
        raise LocalSplitError("local split: needs a gap > 0 (two planes)")
    times: dict[str, float] = {}
    t = time.perf_counter()
    n, p0, half = np.asarray(plane.normal, float), np.asarray(plane.point, float), 0.5 * gap_mm
    faces = subshapes(lattice, TopAbs_FACE)
    fb = face_boxes(faces)
    hc = (0.5 * (fb[:, :3] + fb[:, 3:]) - p0) @ n
    local = _slab_hit(fb, p0, n, half)
    holder_boxes = face_boxes(list(holders)).reshape(-1, 6)
    tool_boxes = [np.array([holder_boxes[k]] + ([] if c is None else [face_boxes([c])[0]]))
                  for k, c in enumerate(cutters)]
    for boxes in tool_boxes:
        for box in boxes:
            local |= _touch(fb, box)
    local_idx = np.nonzero(local)[0]
    local_faces = [faces[i] for i in local_idx.tolist()]
    far = ~local
    far_top = far & (hc > 0)
    far_bottom = far & (hc < 0)
    # The planes reach 10 mm past every local face and holder (a cap is never on their rim).
    boxes = np.concatenate([fb[local], holder_boxes] + [b for b in tool_boxes])
    corners = np.concatenate([boxes[:, :3], boxes[:, 3:], p0[None]])
    size = float(np.linalg.norm(corners - p0, axis=1).max()) + 10.0
    known = None
    if face_volumes is not None and len(face_volumes) == len(faces):
        known = np.asarray(face_volumes, float)[local_idx]
    groups = split_groups(local_faces, tool_boxes, p0, n, half)
    count = SPLIT_JOBS if jobs is None else jobs
    forkable = "fork" in multiprocessing.get_all_start_methods()
    plan = _jobs(groups, [len(subshapes(h, TopAbs_FACE)) for h in holders], count if forkable else 1)
    times["select"] = time.perf_counter() - t

    t = time.perf_counter()
    if len(plan) == 1:
        kept = [_fuse_keep(local_faces, plan[0][0], plan[0][1], holders, cutters, bars, plane, half, size, known,
                           fb[local_idx])]
    else:
        edges, vertices = TopTools_IndexedMapOfShape(), TopTools_IndexedMapOfShape()
        comp = compound(local_faces)
        TopExp.MapShapes_s(comp, TopAbs_EDGE, edges)
        TopExp.MapShapes_s(comp, TopAbs_VERTEX, vertices)
        _JOB = {"jobs": plan, "local_faces": local_faces, "holders": list(holders), "cutters": list(cutters),
                "bars": bars, "plane": plane, "half": half, "size": size, "known": known,
                "local_boxes": fb[local_idx], "edges": edges, "vertices": vertices}
        try:
            merged, times["jobs"] = _run_jobs(len(plan), edges, vertices)
        finally:
            _JOB = None
        _recheck(merged)
        kept = [k for k, _, _ in merged]
        times["merge"] = time.perf_counter() - t - times["jobs"]
    for k in kept:
        for name, v in k.seconds.items():
            times[name] = max(times.get(name, 0.0), v)  # the longest job's (they run side by side)
    fused = set().union(*(k.fused for k in kept))
    unfused = tuple(k for k in range(len(holders)) if k not in fused)

    t = time.perf_counter()
    # The boundary: (face, side, from the lattice, volume), the unsplit local faces with what the builder measured.
    boundary = []
    for k in kept:
        boundary += list(zip(k.pieces, k.side.tolist(), k.from_lattice.tolist(), k.volume.tolist(),
                             k.boxes[:len(k.pieces)]))
    whole = [(j, side) for k in kept for j, side in k.whole]
    if whole:
        idx = [j for j, _ in whole]
        vols = known[idx] if known is not None else np.full(len(idx), np.nan)
        missing = np.isnan(vols)
        if missing.any():
            vols = vols.copy()
            vols[missing] = _face_volumes([local_faces[j] for j in np.array(idx)[missing].tolist()], FAR_REL_ERROR)
        boundary += [(local_faces[j], side, True, float(v), fb[local_idx[j]])
                     for (j, side), v in zip(whole, vols.tolist())]
    caps = {c: [f for k in kept for f in k.caps[c]] for c in (0, 1)}
    cap_boxes = {c: [k.boxes[len(k.pieces) + len(k.caps[0]) * c:][:len(k.caps[c])] for k in kept] for c in (0, 1)}
    cap_vol = {c: np.concatenate([k.cap_volumes[c] for k in kept]) for c in (0, 1)}
    sides = np.array([s for _, s, _, _, _ in boundary], int)
    piece_vol = np.array([v for _, _, _, v, _ in boundary], float)
    groups_of, side_lists = {}, {}
    for name, sign, far_mask, cap in (("top", 1, far_top, 0), ("bottom", -1, far_bottom, 1)):
        far_idx = np.nonzero(far_mask)[0].tolist()
        mine = [k for k, s in enumerate(sides.tolist()) if s == sign]
        side_lists[name] = (far_idx, mine, cap)
        groups_of[name] = _components([faces[i] for i in far_idx] + [boundary[k][0] for k in mine] + caps[cap],
                                      holder_boxes)
    times["assemble"] = time.perf_counter() - t

    t = time.perf_counter()
    if face_volumes is not None and len(face_volumes) == len(faces):
        lattice_vol = np.asarray(face_volumes, float)
    else:
        lattice_vol = _face_volumes(faces, FAR_REL_ERROR)
    far_vol = np.where(far, lattice_vol, 0.0)
    from_lattice = np.array([lat for _, _, lat, _, _ in boundary], bool)
    # The union without the gap: the lattice's volume, less its local pieces inside holders and
    # cutters, plus the holders' and cutters' pieces on the union's boundary. Its difference from
    # top + bottom + gap + crumbs is that of the local faces from their pieces.
    unsplit = float(lattice_vol.sum() - sum(k.dropped_mm3 for k in kept) + piece_vol[~from_lattice].sum())
    gap = float(piece_vol[sides == 0].sum() - cap_vol[0].sum() - cap_vol[1].sum())
    out, volumes, dropped, near, near_boxes = {}, {}, {}, {}, {}
    for name, (far_idx, mine, cap) in side_lists.items():
        side_faces = [faces[i] for i in far_idx] + [boundary[k][0] for k in mine] + caps[cap]
        side_vols = np.concatenate([far_vol[far_idx], piece_vol[mine], cap_vol[cap]])
        index = {id(f): v for f, v in zip(side_faces, side_vols)}
        solids = sorted(((g, float(sum(index[id(f)] for f in g))) for g in groups_of[name]), key=lambda s: -s[1])
        main, rest = solids[0], [v for _, v in solids[1:]]
        if main[1] <= 0:
            raise LocalSplitError(f"local split: {name} has no volume")
        if rest and max(rest) > max_fragment_fraction * main[1]:
            raise LocalSplitError(f"the split leaves {name} in {len(solids)} pieces; the second is {max(rest):.1f} mm3 "
                                  f"({100 * max(rest) / main[1]:.1f} % of the main one), too large to drop")
        out[name] = _solid(main[0])
        volumes[name] = main[1]
        dropped[name] = rest
        near[name] = [boundary[k][0] for k in mine] + caps[cap]
        near_boxes[name] = np.concatenate([np.array([boundary[k][4] for k in mine]).reshape(-1, 6)] + cap_boxes[cap])
    times["volumes"] = time.perf_counter() - t
    # The nearest face of a side is the nearest of the jobs' nearest ones.
    apart = {"top": min(k.apart[1] for k in kept), "bottom": max(k.apart[-1] for k in kept)}
    return LocalSplit(out["top"], out["bottom"], volumes, unsplit, gap, dropped, len(local_faces), len(faces),
                      unfused, near, near_boxes, apart, {k: round(v, 3) for k, v in times.items()})
