"""The union of a cluster's directly built hubs as faces: OCCT splits them, numpy keeps the outside.

A cluster (:mod:`splintcad.brep.hubs`) is a few nodes whose hubs touch each other
beyond their cut disks. Each hub is still built face by face
(:mod:`splintcad.brep.hub_faces`) and left open at its cut edges. OCCT's general
fuse (``BOPAlgo_Builder``) only splits the open hubs' faces where they cross
(fusing them as closed solids would also intersect their closing disks and
classify every split face against every solid), and every split face is kept
or dropped by one point inside it: on the union's boundary exactly when it lies
outside every *other* hub, which is a sphere and bar pieces (cylinders up to
their cut planes) tested in closed form (:class:`HubRegion`).

Checks (a failure raises :class:`~splintcad.errors.StageError`, and the caller
fuses the cluster instead): no split face has its point within
``CLASSIFY_TOLERANCE_MM`` of another hub's boundary; no cut edge of a bar that
leaves the cluster is split or lost; with those cut edges closed by disks, the
kept faces use every edge exactly twice. The caller compares the pieces and
the volume with a mesh union.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from OCP.BOPAlgo import BOPAlgo_Builder
from OCP.BOPTools import BOPTools_AlgoTools3D
from OCP.BRep import BRep_Tool
from OCP.BRepBuilderAPI import BRepBuilderAPI_MakeFace, BRepBuilderAPI_MakeWire
from OCP.gp import gp_Pnt, gp_Pnt2d
from OCP.IntTools import IntTools_Context
from OCP.TopAbs import TopAbs_EDGE, TopAbs_FACE
from OCP.TopExp import TopExp
from OCP.TopoDS import TopoDS, TopoDS_Edge
from OCP.TopTools import TopTools_IndexedDataMapOfShapeListOfShape, TopTools_IndexedMapOfShape, TopTools_ListOfShape
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from ..errors import StageError
from .occ import compound

CLASSIFY_TOLERANCE_MM = 1e-6
"""A split face's inner point this close to another hub's boundary cannot be classified."""


@dataclass(frozen=True)
class HubRegion:
    """The solid a hub's faces bound, for inside tests: a sphere and bar pieces.

    Attributes:
        centre: (3,) the node, mm.
        radius: the sphere's radius, mm.
        out: (m, 3) unit directions of the hub's bars, away from the node.
        bar_radius: the bars' radius, or each bar's, mm.
        plane_normal, plane_offset: (m, 3) and (m,): piece k is the part of its
            cylinder (axis through ``centre`` along ``out[k]``) beyond the node
            and where ``plane_normal[k] . x < plane_offset[k]`` (its cut, or for a
            bar it carries whole, its end inside the far node's sphere).
    """

    centre: np.ndarray
    radius: float
    out: np.ndarray
    bar_radius: float | np.ndarray
    plane_normal: np.ndarray
    plane_offset: np.ndarray

    def depth(self, p: np.ndarray) -> np.ndarray:
        """(n,) how deep points p lie inside the region (mm; negative: outside), as the largest over
        its primitives of the least distance to their bounding surfaces."""
        q = p - self.centre
        sphere = self.radius - np.linalg.norm(q, axis=1)
        if not len(self.out):
            return sphere
        axial = q @ self.out.T  # (n, m)
        radial = np.sqrt(np.maximum((q ** 2).sum(axis=1)[:, None] - axial ** 2, 0.0))
        plane = self.plane_offset[None, :] - p @ self.plane_normal.T
        piece = np.minimum(np.minimum(self.bar_radius - radial, axial), plane)
        return np.maximum(sphere, piece.max(axis=1))


def _images(op: BOPAlgo_Builder, shape) -> list:
    """What the general fuse made of a shape: its split parts, or itself when it was not split."""
    # A copy, emptied from the front: iterating an OCP list in Python ends in a C++ exception (slow).
    rest, parts = TopTools_ListOfShape(), []
    rest.Assign(op.Modified(shape))
    while rest.Extent():
        parts.append(TopoDS.Face_s(rest.First()))
        rest.RemoveFirst()
    return parts if parts else [shape]


def union_faces(hubs: list[tuple[list, HubRegion]],
                cut_edges: list[tuple[TopoDS_Edge, bool]]) -> tuple[list, list, int]:
    """The faces of the union of ``hubs`` (each its faces and its region), the disks that close its
    ``cut_edges`` (edge, whether the disk faces along the edge's bar away from its hub), and how
    many connected pieces the closed faces make."""
    op = BOPAlgo_Builder()
    for faces, _ in hubs:
        op.AddArgument(compound(faces))
    op.Perform()
    if op.HasErrors():
        raise StageError("the general fuse of the cluster's hub faces failed")
    context = IntTools_Context()
    kept = []
    for h, (faces, _) in enumerate(hubs):
        parts = [p for f in faces for p in _images(op, f)]
        pts = np.empty((len(parts), 3))
        for n, part in enumerate(parts):
            p, uv = gp_Pnt(), gp_Pnt2d()
            if BOPTools_AlgoTools3D.PointInFace_s(part, p, uv, context) != 0:
                raise StageError("no point found inside a split face of the cluster")
            pts[n] = (p.X(), p.Y(), p.Z())
        depth = np.full(len(parts), -np.inf)
        for other, (_, region) in enumerate(hubs):
            if other != h:
                depth = np.maximum(depth, region.depth(pts))
        if (np.abs(depth) < CLASSIFY_TOLERANCE_MM).any():
            raise StageError("a split face of the cluster lies on another hub's boundary")
        kept += [part for part, d in zip(parts, depth) if d < 0]
    disks = []
    for edge, along in cut_edges:
        if op.Modified(edge).Extent():
            raise StageError("a cut edge of the cluster is split: the cluster plan missed a contact")
        disk = BRepBuilderAPI_MakeFace(BRepBuilderAPI_MakeWire(edge).Wire(), True).Face()
        disks.append(disk if along else TopoDS.Face_s(disk.Reversed()))
    return kept, disks, _closed_pieces(kept + disks)


def _closed_pieces(faces: list) -> int:
    """Connected pieces of faces that use every edge exactly twice (else StageError); a pole's
    degenerate edge is used once."""
    comp = compound(faces)
    uses, index = TopTools_IndexedDataMapOfShapeListOfShape(), TopTools_IndexedMapOfShape()
    TopExp.MapShapesAndAncestors_s(comp, TopAbs_EDGE, TopAbs_FACE, uses)
    TopExp.MapShapes_s(comp, TopAbs_FACE, index)
    rows, cols = [], []
    for i in range(1, uses.Extent() + 1):
        around = uses.FindFromIndex(i)
        if around.Extent() == 1 and BRep_Tool.Degenerated_s(TopoDS.Edge_s(uses.FindKey(i))):
            continue
        if around.Extent() != 2:
            raise StageError(f"an edge of the cluster's union bounds {around.Extent()} faces, not 2")
        rows.append(index.FindIndex(around.First()) - 1)
        cols.append(index.FindIndex(around.Last()) - 1)
    n = index.Extent()
    graph = coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(n, n))
    return int(connected_components(graph, directed=False)[0])
