"""Node hubs: the B-rep built node by node, then sewn (the first way of :func:`splintcad.brep.solid.build_solid`).

Every bar is cut once, where its cross-section is clear of everything else
(:mod:`splintcad.brep.hub_plan`). A node's *hub* is its sphere united with its
bars' pieces on its side of the cuts; neighbouring hubs meet only on the cut
disks, so the solid is the hubs' faces minus those disks, sewn along the cut
curves (:func:`sew_clusters`): no boolean between hubs.

A hub of one node is built face by face (:mod:`splintcad.brep.hub_faces`,
:func:`run_direct`), whatever its bars' radii; nodes whose pieces would
touch elsewhere form a *cluster* (:func:`run_cluster`), whose bars between its
own nodes stay whole, each carried by one end, so every hub in it is still a
one-node hub. The cluster's hubs are left open and split where they cross by
OCCT's general fuse, and the split faces outside every other hub are kept
(:mod:`splintcad.brep.hub_cluster`). Should that fail, the hubs closed with
their cut disks are fused, then the primitives, batched, then one at a time
(``docs/brep.md`` lists the order and the tests that reach each way).

A bar piece's cylinder is located at its own node: OCCT recognises a
cylinder-sphere intersection as a circle only when the cylinder's axis location
is exactly the sphere's centre (``IntAna_QuadQuadGeo`` compares with 0.0), so
every curve in a fused hub is an exact circle or ellipse. The two pieces of a
cut bar share one frame, so their cut curves are the same curve with the same
parameters, which the sewing merges exactly (``SEW_TOLERANCE_MM``).

Every cluster is checked: split faces, no cut edge split and every edge used
twice once the cut disks close them; a fused cluster, exactly one whole planar
disk per cut bar; both, pieces and volume within 0.2 % of the mesh union of the
same primitives. Directly built hubs are covered by the final checks of the
whole solid. A failure raises :class:`~splintcad.errors.StageError`.
"""

from __future__ import annotations

import itertools
import time
from dataclasses import dataclass

import numpy as np
from OCP.BRep import BRep_Builder
from OCP.BRepAdaptor import BRepAdaptor_Curve, BRepAdaptor_Surface
from OCP.BRepAlgoAPI import BRepAlgoAPI_Common
from OCP.BRepBuilderAPI import (
    BRepBuilderAPI_MakeFace,
    BRepBuilderAPI_MakeSolid,
    BRepBuilderAPI_MakeWire,
    BRepBuilderAPI_Sewing,
)
from OCP.BRepGProp import BRepGProp_Domain, BRepGProp_Face, BRepGProp_Vinert
from OCP.BRepLib import BRepLib
from OCP.BRepPrim import BRepPrim_Cylinder
from OCP.BRepPrimAPI import BRepPrimAPI_MakeHalfSpace, BRepPrimAPI_MakeSphere
from OCP.GeomAbs import GeomAbs_Circle, GeomAbs_Ellipse, GeomAbs_Plane
from OCP.gp import gp_Ax2, gp_Dir, gp_Pln, gp_Pnt
from OCP.TopAbs import TopAbs_EDGE, TopAbs_FACE, TopAbs_SHELL, TopAbs_WIRE
from OCP.TopoDS import TopoDS_Shape, TopoDS_Shell
from OCP.TopTools import TopTools_IndexedMapOfShape

from ..errors import StageError
from ..progress import track
from .bars import BarSet, bar_trims, sphere_frames
from .hub_cluster import HubRegion, union_faces
from .hub_faces import NotDirect, hub_faces, many_hub_faces
from .hub_plan import bar_frames, envelope_reach, plan_clusters, plan_cuts, plan_tilted_cuts
from .mesh_check import CHECK_SEGMENTS, VOLUME_TOLERANCE, mesh_of_segments
from .occ import compound, from_binary, fuse, solids_of, subshapes, to_binary, volume_and_centre
from .workers import PendingMesh, current_bars, worker_pool

SEW_TOLERANCE_MM = 1e-6
"""Sewing tolerance: the shared cut circles are the same curve, so tiny."""


# --------------------------------------------------------------------------
# one cluster (runs in a worker process; the bars are workers.current_bars())
# --------------------------------------------------------------------------
_CACHE: dict = {}


def _geometry(bars: BarSet) -> dict:
    """Per-bar frames, trims and envelope reach, and per-node sphere frames, computed once per process."""
    if _CACHE.get("bars") is not bars:
        d, seam, length = bar_frames(bars)
        t0, t1 = bar_trims(bars)
        _CACHE.update(bars=bars, d=d, seam=seam, length=length, t0=t0, t1=t1, reach=envelope_reach(bars),
                      sphere=sphere_frames(bars))
    return _CACHE


def _cylinder(centre: np.ndarray, direction: np.ndarray, seam: np.ndarray, radius: float,
              v0: float, v1: float) -> TopoDS_Shape:
    """Solid cylinder whose axis is *located at* ``centre`` (see the module docstring), axial extent v0..v1 mm."""
    prim = BRepPrim_Cylinder(gp_Ax2(gp_Pnt(*centre.tolist()), gp_Dir(*direction.tolist()), gp_Dir(*seam.tolist())),
                             float(radius), float(v1))
    prim.VMin(float(v0))
    prim.VMax(float(v1))
    return BRepBuilderAPI_MakeSolid(prim.Shell()).Solid()


def _cut_normals(d: np.ndarray, seam: np.ndarray, r: float | np.ndarray, tilt: np.ndarray) -> np.ndarray:
    """Unit normals (towards the bar's second node) of cut planes tilted by (s, t) on bars along d
    with seams ``seam`` (rows, or one bar): the plane meets the cylinder at w(u) = v + s cos u + t sin u."""
    normal = np.asarray(r, float)[..., None] * d - tilt[..., :1] * seam - tilt[..., 1:] * np.cross(d, seam)
    return normal / np.linalg.norm(normal, axis=-1, keepdims=True)


def _piece(bars: BarSet, k: int, node: int, cut: np.ndarray, whole: bool, solid: bool = True,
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
            if not op.IsDone() or len(solids_of(op.Shape())) != 1:
                raise StageError(f"cutting bar {k} by its tilted plane failed")
            shape = solids_of(op.Shape())[0]
    return shape, (c + (v0 - ext[0]) * d, c + (v1 + ext[1]) * d), trim


def _sphere(bars: BarSet, node: int) -> TopoDS_Shape:
    f = _geometry(bars)["sphere"][node]
    return BRepPrimAPI_MakeSphere(gp_Ax2(gp_Pnt(*bars.nodes[node].tolist()), gp_Dir(*f[0].tolist()),
                                         gp_Dir(*f[1].tolist())), float(bars.node_radius[node])).Shape()


def _cluster_parts(bars: BarSet, nodes: np.ndarray, cut: np.ndarray, solids: bool = True,
                   tilt: np.ndarray | None = None):
    """OCCT primitives of a cluster (only if ``solids``), the same primitives as segments and tilted
    cut planes for the mesh check (:func:`splintcad.brep.mesh_check.mesh_of_segments`), and the cut-bar count."""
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


def _owners(bars: BarSet, nodes: np.ndarray) -> np.ndarray:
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


def _hub_bars(bars: BarSet, node: int, cut: np.ndarray, owner: np.ndarray,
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


def _hub_primitives(bars: BarSet, node: int, cut: np.ndarray, owner: np.ndarray,
                    tilt: np.ndarray | None = None) -> list:
    """The hub of ``node`` as OCCT primitives (its sphere and bar cylinders), for a fuse."""
    ks = _hub_bars(bars, node, cut, owner)[0]
    return [_sphere(bars, node)] + [_piece(bars, k, node, cut, whole=owner[k] == node, tilt=tilt)[0]
                                    for k in ks.tolist()]


def _cluster_solids(bars: BarSet, nodes: np.ndarray, cut: np.ndarray,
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


def _cluster_union(bars: BarSet, nodes: np.ndarray, cut: np.ndarray,
                   tilt: np.ndarray | None = None) -> tuple[list, list, int]:
    """The cluster's union as faces, every hub built directly and left open at its cuts
    (:func:`splintcad.brep.hub_cluster.union_faces`): the kept faces, the disks closing the bars that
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
        hubs.append((subshapes(shape, TopAbs_FACE), region))
    for v in nodes.tolist():
        ks, _, v_cut, _, tilts = _hub_bars(bars, v, cut, owner, tilt)
        c = bars.nodes[v]
        if not len(ks):  # all its bars carried by its neighbours: a bare sphere
            none = np.zeros((0, 3))
            region = HubRegion(c, float(bars.node_radius[v]), none, 0.0, none, np.zeros(0))
            hubs.append((subshapes(_sphere(bars, v), TopAbs_FACE), region))
            continue
        faces, cuts, sign = _direct_hub(bars, v, cut, owner, tilt)
        d, r = g["d"][ks], bars.bar_radius[ks]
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
    if BRepAdaptor_Surface(face).GetType() != GeomAbs_Plane or len(subshapes(face, TopAbs_WIRE)) != 1:
        return False
    conics = []
    for e in subshapes(face, TopAbs_EDGE):
        curve = BRepAdaptor_Curve(e)
        if curve.GetType() == GeomAbs_Circle:
            c, radii = curve.Circle().Location(), (curve.Circle().Radius(),) * 2
        elif curve.GetType() == GeomAbs_Ellipse:
            c, radii = curve.Ellipse().Location(), (curve.Ellipse().MajorRadius(), curve.Ellipse().MinorRadius())
        else:
            return False
        conics.append((c.X(), c.Y(), c.Z()) + radii)
    return bool(conics) and bool(np.ptp(np.array(conics), axis=0).max() < 1e-7)


@dataclass(frozen=True, eq=False)
class ClusterJob:
    """One cluster for a worker: its nodes, every bar's cut (as :func:`plan_cuts` gives it), whether to
    build it from directly built hubs, and every bar's cut tilt (as :func:`plan_tilted_cuts` gives it) or None."""

    nodes: np.ndarray
    cut: np.ndarray
    direct: bool
    tilt: np.ndarray | None = None


@dataclass(frozen=True)
class ClusterResult:
    """A built and checked cluster.

    Attributes:
        brep: binary BRep (:func:`~splintcad.brep.occ.to_binary`) of its faces (a compound; cut disks
            left out when sewn).
        volume_mm3: its volume.
        mesh_volume_mm3: the volume of the mesh union of the same primitives it was checked against.
        direct_hubs: its hubs built directly (face by face).
        face_volume_mm3: what its faces other than the cut disks add to the sewn solid (:func:`face_volume`).
        way: how it was built: ``"faces"`` (split hub faces, :func:`_cluster_union`), ``"from_hubs"``,
            ``"batched"`` or ``"one_by_one"``.
        sewn_face_volumes: what each of its faces that is sewn (all but the planar ones, in the
            order of the BRep's faces) adds to the volume (:func:`face_volumes`).
    """

    brep: bytes
    volume_mm3: float
    mesh_volume_mm3: float
    direct_hubs: int
    face_volume_mm3: float
    way: str
    sewn_face_volumes: tuple[float, ...] = ()


@dataclass(frozen=True, eq=False)
class DirectJob:
    """One-node hubs for a worker to build directly: their nodes, every bar's cut and tilt (or None)."""

    nodes: np.ndarray
    cut: np.ndarray
    tilt: np.ndarray | None = None


@dataclass(frozen=True)
class DirectResult:
    """Directly built one-node hubs.

    Attributes:
        brep: binary BRep (:func:`~splintcad.brep.occ.to_binary`) of a compound of their faces.
        refused: the nodes that cannot be built directly and must be fused.
        face_volume_mm3: what the faces add to the sewn solid (as :func:`face_volume` integrates them;
            in closed form, :func:`splintcad.brep.hub_faces.hub_faces`).
        face_volumes: the same per face, in the order of the BRep's faces.
    """

    brep: bytes
    refused: tuple[int, ...]
    face_volume_mm3: float
    face_volumes: tuple[float, ...] = ()


@dataclass(frozen=True, eq=False)
class HubsResult:
    """The solid of all bars built from node hubs (:func:`fuse_hubs`).

    Attributes:
        shape: a compound of the sewn solids.
        volume_mm3: its volume, summed over its faces (:func:`face_volume`).
        mesh: the mesh union of all bars for the final check, maybe still being computed by a
            worker (:attr:`mesh_volume_mm3` and :attr:`mesh_pieces` wait for it).
        timing: counts and times of the route (clusters, cluster_nodes, direct_hubs, plan_s, hubs_s, sew_s...).
        face_volumes: what each face of ``shape`` (``subshapes`` order) adds to the volume, or None.
    """

    shape: TopoDS_Shape
    volume_mm3: float
    mesh: PendingMesh
    timing: dict
    face_volumes: np.ndarray | None = None

    @property
    def mesh_volume_mm3(self) -> float:
        """Volume of the mesh union of all bars (mm^3), waiting for it."""
        return self.mesh.result()[0]

    @property
    def mesh_pieces(self) -> int:
        """Connected pieces of the mesh union of all bars, waiting for it."""
        return self.mesh.result()[1]

    def close(self) -> None:
        """End the worker still computing the mesh union, if any (the result is not wanted)."""
        self.mesh.close()


def run_cluster(job: ClusterJob) -> ClusterResult:
    """Worker: build one cluster and check it, the first of its ways that passes."""
    bars = current_bars()
    nodes, cuts, direct, tilt = job.nodes, job.cut, job.direct, job.tilt
    (a, b, r, trims), cut = _cluster_parts(bars, nodes, cuts, solids=False, tilt=tilt)[1:]
    mesh = mesh_of_segments(a, b, r, bars.nodes[nodes], bars.node_radius[nodes], CHECK_SEGMENTS, trims)
    mv, pieces = mesh.volume(), len(mesh.decompose())

    def problem(shape: TopoDS_Shape) -> tuple[str | None, float, list]:
        """What is wrong with a fused cluster (None: nothing), its volume (mm^3, to 1e-3) and its planar faces."""
        vol, solids = volume_and_centre(shape, rel_error=1e-3)[0], len(solids_of(shape))
        if solids != pieces or abs(vol - mv) > VOLUME_TOLERANCE * mv:
            return f"{solids} solids ({pieces} expected), volume {vol:.1f} mm3 vs mesh union {mv:.1f} mm3", vol, []
        planar = [f for f in subshapes(shape, TopAbs_FACE) if BRepAdaptor_Surface(f).GetType() == GeomAbs_Plane]
        if len(planar) != cut or not all(_is_disk(f) for f in planar):
            return (f"{len(planar)} planar faces for {cut} cut bars "
                    "(a cut disk is not whole: the cluster plan missed a contact)"), vol, planar
        return None, vol, planar

    def from_hubs() -> tuple[TopoDS_Shape, int]:
        solids, n = _cluster_solids(bars, nodes, cuts, tilt)
        if not n:
            raise NotDirect("no hub of the cluster can be built directly")
        return fuse(solids), n

    def batched() -> tuple[TopoDS_Shape, int]:
        return fuse(_cluster_parts(bars, nodes, cuts, tilt=tilt)[0]), 0

    def one_by_one() -> tuple[TopoDS_Shape, int]:
        shapes = _cluster_parts(bars, nodes, cuts, tilt=tilt)[0]
        shape = shapes[0]
        for nxt in shapes[1:]:
            shape = fuse([shape, nxt])
        return shape, 0

    def from_faces() -> ClusterResult:
        kept, disks, found = _cluster_union(bars, nodes, cuts, tilt)
        per_face = face_volumes(kept)
        contribution = float(per_face.sum())
        vol = contribution + face_volume(disks)
        if found != pieces or abs(vol - mv) > VOLUME_TOLERANCE * mv:
            raise StageError(f"{found} pieces ({pieces} expected), volume {vol:.1f} mm3 vs mesh union "
                             f"{mv:.1f} mm3")
        return ClusterResult(to_binary(compound(kept)), vol, mv, len(nodes), contribution, "faces",
                             tuple(per_face.tolist()))

    problems = []
    if direct:  # the hubs' faces split where they cross, no closed solids to fuse
        try:
            return from_faces()
        except (NotDirect, StageError) as exc:
            problems.append(f"hub faces: {exc}")
    # Then the direct hubs fused (far cheaper than the primitives); else one batched fuse of the
    # primitives; else, for a multi-node cluster (a batched fuse of a cluster can break into many solids),
    # one primitive at a time. A single hub has no third way.
    ways = ([from_hubs] if direct else []) + [batched] + ([one_by_one] if len(nodes) > 1 else [])
    for way in ways:
        try:
            shape, n = way()
        except (NotDirect, StageError) as exc:
            problems.append(str(exc))
            continue
        why, vol, disks = problem(shape)
        if why is None:
            sewn = face_volumes([f for f in subshapes(shape, TopAbs_FACE)
                                 if BRepAdaptor_Surface(f).GetType() != GeomAbs_Plane])
            return ClusterResult(to_binary(shape), vol, mv, n, vol - face_volume(disks), way.__name__,
                                 tuple(sewn.tolist()))
        problems.append(why)
    raise StageError(f"hub of nodes {nodes.tolist()}: " + "; ".join(problems))


# --------------------------------------------------------------------------
# all clusters, sewn
# --------------------------------------------------------------------------
def face_volumes(faces) -> np.ndarray:
    """(n,) what each of ``faces`` adds to the volume of a solid it bounds (mm^3; see :func:`face_volume`)."""
    origin = gp_Pnt(0.0, 0.0, 0.0)
    return np.array([BRepGProp_Vinert(BRepGProp_Face(f, True), BRepGProp_Domain(f), origin, 1e-3).Mass()
                     for f in faces], float)


def face_volume(faces) -> float:
    """What ``faces`` (a list, or a shape: its faces) add to the volume of a solid they bound (mm^3):
    each face's cone to the origin, integrated as OCCT does for a solid (adaptive, to 1e-3).

    About one fixed point these add up: the sewn solid's volume is the sum over
    the hubs and clusters sewn into it, computed by the workers that built
    them. (BRepGProp's own functions integrate about a point of their choosing,
    which is only the same for a closed shape.)
    """
    if isinstance(faces, TopoDS_Shape):
        faces = subshapes(faces, TopAbs_FACE)
    origin = gp_Pnt(0.0, 0.0, 0.0)
    return float(sum(BRepGProp_Vinert(BRepGProp_Face(f, True), BRepGProp_Domain(f), origin, 1e-3).Mass()
                     for f in faces))


def sew_clusters(shapes: list[TopoDS_Shape], faces: list = ()) -> TopoDS_Shape:
    """Sew the fused clusters' faces, cut disks left out, and the directly built hubs' ``faces``
    into closed shells, one solid each, and return a compound of the solids.

    Raises :class:`StageError` when an edge stays free or is shared by more
    than two faces, or a shell does not bound a solid.
    """
    return _sew(shapes, faces)[0]


def _sew(shapes: list[TopoDS_Shape], faces: list = ()) -> tuple[TopoDS_Shape, BRepBuilderAPI_Sewing, list]:
    """:func:`sew_clusters`, also returning the sewing and the faces given to it, in order.

    With directly built hubs only, every cut edge meets its twin whole (the
    same curve, the same range), so the sewing neither cuts edges nor looks
    for degenerate ones (40 % of its time); a fused cluster's tilted cut may
    come split in two, which needs the cutting."""
    sew = BRepBuilderAPI_Sewing(SEW_TOLERANCE_MM, True, bool(shapes), bool(shapes), False)
    added = [f for shape in shapes for f in subshapes(shape, TopAbs_FACE)
             if BRepAdaptor_Surface(f).GetType() != GeomAbs_Plane] + list(faces)
    for f in added:
        sew.Add(f)
    sew.Perform()
    if sew.NbFreeEdges() or sew.NbMultipleEdges():
        raise StageError(f"sewing the hubs left {sew.NbFreeEdges()} free and {sew.NbMultipleEdges()} "
                         "multiple edges")
    solids = []
    for shell in subshapes(sew.SewedShape(), TopAbs_SHELL):
        sol = BRepBuilderAPI_MakeSolid(shell).Solid()
        # Sewing may turn a shell the other way round: orient it so the solid is its inside.
        if not BRepLib.OrientClosedSolid_s(sol):
            raise StageError("a sewn shell does not bound a solid")
        solids.append(sol)
    # A compound even for one solid, like a fuse result (build123d's Part wants one).
    return compound(solids), sew, added


def sewn_volumes(shape: TopoDS_Shape, sew: BRepBuilderAPI_Sewing, added: list, volumes) -> np.ndarray | None:
    """(n,) what each face of the sewn ``shape`` (in ``subshapes`` order) adds to its volume, from the
    ``volumes`` of the ``added`` faces they were sewn from; None when they do not add up to the same
    total (a face the sewing turned over)."""
    sewn = TopTools_IndexedMapOfShape()
    value = []
    for f, v in zip(added, volumes):
        g = sew.Modified(f) if sew.IsModified(f) else f
        sewn.Add(g)
        # The same face the other way round adds the opposite.
        value.append(v if g.Orientation() == f.Orientation() else -v)
    out = []
    for f in subshapes(shape, TopAbs_FACE):
        i = sewn.FindIndex(f)
        if i == 0:
            return None
        g = sewn.FindKey(i)
        out.append(value[i - 1] if f.Orientation() == g.Orientation() else -value[i - 1])
    out = np.array(out, float)
    total = float(np.sum(volumes))
    if len(out) != len(added) or abs(out.sum() - total) > 1e-9 * max(abs(total), 1.0):
        return None
    return out


def _direct_hub(bars: BarSet, node: int, cut: np.ndarray, owner: np.ndarray | None = None,
                tilt: np.ndarray | None = None, volumes: bool = False) -> tuple:
    """The faces, cut edges and bar signs of ``node``'s hub built without a boolean
    (:func:`splintcad.brep.hub_faces.hub_faces`); ``owner`` as :func:`_owners` gives it (default: every bar
    cut), ``tilt`` as :func:`plan_tilted_cuts` gives it (default: none). With ``volumes`` also what
    each of its faces adds to the volume (mm^3, closed form, as :func:`face_volumes` integrates them)."""
    args = _direct_hub_args(bars, node, cut, owner, tilt)
    out = hub_faces(*args, volumes=volumes)
    return (*out[:2], args[5], *out[2:])


def _direct_hub_args(bars: BarSet, node: int, cut: np.ndarray, owner: np.ndarray | None = None,
                     tilt: np.ndarray | None = None) -> tuple:
    """The arguments of :func:`~splintcad.brep.hub_faces.hub_faces` for ``node``'s hub (see
    :func:`_direct_hub`; the bar signs are the sixth); raises NotDirect for a hub without bars."""
    g = _geometry(bars)
    owner = np.full(len(bars.edges), CUT) if owner is None else owner
    ks, sign, v_cut, origin, tilts = _hub_bars(bars, node, cut, owner, tilt)
    if not len(ks):
        raise NotDirect("the node's hub has no bars")
    return (bars.nodes[node], float(bars.node_radius[node]), bars.bar_radius[ks], g["d"][ks], g["seam"][ks],
            sign, v_cut, origin, tilts)


def run_direct(job: DirectJob) -> DirectResult:
    """Worker: build one-node hubs directly; the nodes that cannot be are returned as refused."""
    bars = current_bars()
    nodes, cut, tilt = job.nodes, job.cut, job.tilt
    faces, refused, per_face = [], [], []
    args: dict[int, tuple] = {}
    for node in nodes.tolist():
        try:
            args[node] = _direct_hub_args(bars, node, cut, tilt=tilt)
        except NotDirect:
            pass
    # Built side by side, their pcurves fitted together (the same faces as one by one).
    built = dict(zip(args, many_hub_faces(list(args.values()), volumes=True)))
    for node in nodes.tolist():
        hub = built.get(node)
        if hub is None or isinstance(hub, NotDirect):
            refused.append(node)
            continue
        faces += hub[0]
        per_face.append(hub[2])  # in closed form
    per_face = np.concatenate(per_face) if per_face else np.zeros(0)
    return DirectResult(to_binary(compound(faces)), tuple(refused), float(per_face.sum()), tuple(per_face.tolist()))


DIRECT_BATCH = 8
"""One-node hubs per worker job: enough that a job's overhead (passing binary BRep) is small beside building them."""

MESH_AFTER = 0.75
"""Fraction of the one-node hub jobs queued before the final check's mesh union (the rest after it).
It takes about half as long as all the hubs, so this way it runs beside the last hubs, the sewing
and the check, and ends with them rather than alone after them (or stealing a core from the hubs
when queued first)."""


def fuse_hubs(bars: BarSet, workers: int,
              direct: bool = True) -> HubsResult:
    """The solid of all bars by clusters of node hubs, sewn.

    With ``direct``, one-node clusters are built face by face
    (:mod:`splintcad.brep.hub_faces`) and larger ones from such hubs' faces split
    where they cross (:func:`_cluster_union`); what cannot be built so is
    fused (:func:`run_cluster`). All of it runs in ``workers`` processes, in a
    fixed order (deterministic); the mesh union of everything for the final check is
    queued behind most of them (:data:`MESH_AFTER`, :class:`~splintcad.brep.workers.PendingMesh`),
    still running while this process sews and the solid is checked.
    """
    pool = worker_pool(bars, workers)
    mesh = None

    def run(fn, jobs):
        return map(fn, jobs) if pool is None else pool.map(fn, jobs, chunksize=1)

    try:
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
        fused_done = run(run_cluster, [ClusterJob(clusters[c], cut, direct, tilt) for c in fused])
        nodes = np.array([clusters[c][0] for c in np.nonzero(single)[0]], dtype=int)
        batches = [nodes[i:i + DIRECT_BATCH] for i in range(0, len(nodes), DIRECT_BATCH)]
        # The mesh union is queued behind most of the hubs: one worker computes it while the other
        # builds the last of them, and it runs on while this process sews and checks the solid.
        head = int(round(MESH_AFTER * len(batches)))
        first = run(run_direct, [DirectJob(b, cut, tilt) for b in batches[:head]])
        mesh = PendingMesh(pool)
        rest = run(run_direct, [DirectJob(b, cut, tilt) for b in batches[head:]])
        direct_done = list(track(itertools.chain(first, rest), "hubs", sizes=[len(b) for b in batches]))
        refused = [n for d in direct_done for n in d.refused]
        timing["direct_hubs"] = len(nodes) - len(refused)
        parts = list(track(fused_done, "clusters", total=len(fused))) + list(run(run_cluster, [ClusterJob(np.array([n]), cut, False, tilt)
                                                          for n in refused]))
        timing["cluster_direct_hubs"] = sum(p.direct_hubs for p in parts)
        timing["union_clusters"] = sum(p.way == "faces" for p in parts)
        timing["hubs_s"] = round(time.perf_counter() - t, 2)
        t = time.perf_counter()
        faces = [f for d in direct_done for f in subshapes(from_binary(d.brep), TopAbs_FACE)]
        shape, sew, added = _sew([from_binary(p.brep) for p in parts], faces)
        volume = sum(p.face_volume_mm3 for p in parts) + sum(d.face_volume_mm3 for d in direct_done)
        per_face = [v for p in parts for v in p.sewn_face_volumes] + [v for d in direct_done for v in d.face_volumes]
        timing["sew_s"] = round(time.perf_counter() - t, 2)
        return HubsResult(shape, volume, mesh, timing,
                          sewn_volumes(shape, sew, added, per_face) if len(per_face) == len(added) else None)
    except BaseException:
        if mesh is not None:
            mesh.close()
        elif pool is not None:
            pool.shutdown()  # an exception on its way: the workers are ended (WorkerPool)
        raise
